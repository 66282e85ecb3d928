"""VIRAT facility entering / exiting from the shipped rule set `events/virat.toml` alone.

Builds a store from ../shared/data/virat (every clip's objects file, a sensor per clip with its
scene's homography as placed by events/sites/virat.toml, each clip's frame 0 an hour after the
previous one's so no two clips share a time), imports the doors, runs `extract --rules virat` and
`evaluate --truth-format virat --map FACILITY_ENTER=ENTER --map FACILITY_EXIT=EXIT`, all through
the CLI, and prints the report.

    .venv/bin/python bench/virat_facility.py [--store DIR] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from iu_tracks.events.sitefile import load_site, scene_matrix  # noqa: E402
from iu_tracks.ingest.read_virat import virat_clip  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "virat"
SITE = ROOT / "events" / "sites" / "virat.toml"
BASE = np.datetime64("2026-01-01T00:00:00", "s")
MAP = ["FACILITY_ENTER=ENTER", "FACILITY_EXIT=EXIT"]


def cli(*args) -> str:
    r = subprocess.run([sys.executable, "-m", "iu_tracks", *map(str, args)], cwd=ROOT, capture_output=True, text=True)
    if r.returncode not in (0, 3):  # 3: some rows rejected (reported), the rest landed
        raise SystemExit(f"iu-tracks {' '.join(map(str, args))} failed ({r.returncode}):\n{r.stderr}")
    return r.stdout


def clips(data=DATA):
    files = sorted((data / "annotations").glob("*.viratdata.objects.txt"))
    return [(virat_clip(f), f, str(BASE + np.timedelta64(3600 * k, "s")) + "Z") for k, f in enumerate(files)]


def build(store: Path, data=DATA, cli=cli) -> list:
    """The store, ingested and extracted; returns the clips (clip, objects file, start)."""
    site = load_site(SITE)
    cli("init", store, "--origin", "38.9,-77.0,0", "-q")
    cs = clips(data)
    with tempfile.TemporaryDirectory() as tmp:
        for clip, f, start in cs:
            H = Path(tmp) / f"{clip}.txt"
            np.savetxt(H, scene_matrix(site[clip[:4]]), delimiter=",")
            fp = ",".join(str(int(v)) for v in site[clip[:4]]["front_px"])
            cli("sensor", "add", store, f"v{clip}", "--homography", H, "--size", "1280x720", "--front-px", fp, "-q")
            cli("ingest", store, f, "--sensor", f"v{clip}", "--format", "virat", "--fps", "23.976", "--start", start,
                "-q")
    cli("objects", "import", store, SITE, "-q")
    cli("extract", store, "--rules", "virat", "-q")
    return cs


def score(store: Path, cs, data=DATA, out_json: Path | None = None, cli=cli) -> dict:
    args = ["evaluate", store, "--truth", data / "annotations", "--truth-format", "virat", "--point-tol", "2"]
    for clip, _, start in cs:
        args += ["--sensor", f"{clip}=v{clip}", "--start", f"{clip}={start}"]
    for m in MAP:
        args += ["--map", m]
    with tempfile.TemporaryDirectory() as tmp:
        j = Path(tmp) / "r.json"
        text = cli(*args, "--json", j, "--list", "40")
        doc = json.loads(j.read_text())
    if out_json:
        out_json.write_text(json.dumps(doc, indent=1))
    doc["text"] = text
    return doc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", type=Path, default=None, help="build the store here (default: a temporary folder)")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        store = a.store or Path(tmp) / "virat"
        cs = build(store)
        print(score(store, cs, out_json=a.json)["text"])


if __name__ == "__main__":
    main()
