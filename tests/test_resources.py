"""Every option that takes a shipped file takes it by name as well as by path (iu_tracks.resources):
`--rules sim`, `--layout review`, `--profile mot`, each shipped file of each folder."""

from __future__ import annotations

import pytest

from iu_tracks.cli import main as cli_main
from iu_tracks.errors import ConfigError
from iu_tracks.events.rules import load_rules
from iu_tracks.ingest.profile import find_profile, load_profile
from iu_tracks.replay.layout import load_layout
from iu_tracks.resources import folder, resolve, shipped
from iu_tracks.store import Site, init_store

RULE_SETS = sorted(shipped("events"))
LAYOUTS = sorted(shipped("replay"))
PROFILES = sorted(shipped("ingest"))


def test_every_folder_ships_what_the_docs_name():
    assert {"default", "sim", "gps-vehicles"} <= set(RULE_SETS) and "composites" not in RULE_SETS
    assert {"default", "review"} <= set(LAYOUTS)
    assert {"mot", "obsmat", "virat"} <= set(PROFILES)


@pytest.mark.parametrize("kind, name", [("events", n) for n in RULE_SETS] + [("replay", n) for n in LAYOUTS]
                         + [("ingest", n) for n in PROFILES])
def test_a_name_a_file_name_and_a_path_resolve_to_the_shipped_file(kind, name, tmp_path, monkeypatch):
    want = folder(kind) / f"{name}.toml"
    monkeypatch.chdir(tmp_path)  # no file of that name here
    assert resolve(kind, name) == want
    assert resolve(kind, f"{name}.toml") == want
    assert resolve(kind, want) == want
    # a file of the name in the working directory is that file, not the shipped one
    (tmp_path / f"{name}.toml").write_text("")
    assert resolve(kind, f"{name}.toml").resolve() == (tmp_path / f"{name}.toml").resolve()


@pytest.mark.parametrize("name", RULE_SETS)
def test_rule_sets_load_by_name(name):
    assert load_rules(name) == load_rules(folder("events") / f"{name}.toml")


@pytest.mark.parametrize("name", LAYOUTS)
def test_layouts_load_by_name(name):
    assert load_layout(name) == load_layout(folder("replay") / f"{name}.toml")


@pytest.mark.parametrize("name", PROFILES)
def test_profiles_load_by_name(name):
    by_name = find_profile(None, name)
    assert by_name == load_profile(folder("ingest") / f"{name}.toml") == find_profile(name)


@pytest.mark.parametrize("kind, what", [("events", "rule set"), ("replay", "layout"), ("ingest", "ingest profile")])
def test_an_unknown_name_lists_the_shipped_ones(kind, what):
    with pytest.raises(ConfigError, match=f"{what} 'no-such' is neither a file nor a shipped {what}") as exc:
        resolve(kind, "no-such")
    assert all(n in str(exc.value) for n in shipped(kind))


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return init_store(tmp_path_factory.mktemp("res") / "s", Site(49.8728, 8.6512, 150.0))


@pytest.mark.parametrize("name", RULE_SETS)
def test_extract_takes_a_rule_set_by_name(store, name, capsys):
    assert cli_main(["extract", str(store), "--rules", name]) == 0
    assert "0 events from 0 observations" in capsys.readouterr().out


def test_a_missing_path_is_left_to_its_loader(tmp_path):
    assert resolve("events", tmp_path / "nope.toml") == tmp_path / "nope.toml"
    with pytest.raises(ConfigError, match="cannot read it"):
        load_rules(tmp_path / "nope.toml")


def test_extract_with_an_unknown_rule_set_says_which_exist(store, capsys):
    assert cli_main(["extract", str(store), "--rules", "nope"]) == 1
    err = capsys.readouterr().err
    assert "rule set 'nope' is neither a file nor a shipped rule set" in err and "gps-vehicles" in err
    assert "Traceback" not in err
