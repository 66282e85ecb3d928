"""The event engine: primitive events (intrinsic, Type I, Type II) from tracks, as declared data.

- `rules`: rule sets (`events/*.toml`) loaded into frozen dataclasses, validated once.
- `engine.extract`: pure and columnar, observations + tracks + site objects -> events DataFrame.
- `runner.run_extract`: the store side (windows, margins, watermarks, one transaction).
- `evaluate`: precision / recall of events against ground truth.

Nothing is imported here so that `import iu_tracks.events` stays cheap and free of side effects.
"""
