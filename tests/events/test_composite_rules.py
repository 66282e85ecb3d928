"""Composite definitions: the shipped ones load, bad ones are a ConfigError naming the key."""

from __future__ import annotations

import copy
import tomllib

import pytest

from iu_tracks.errors import ConfigError
from iu_tracks.events import rules as R
from iu_tracks.resources import folder

SHIPPED = tomllib.loads((folder("events") / "composites.toml").read_text())


def test_shipped_definitions_load():
    rs = R.load_rules(folder("events") / "sim.toml")
    types = {c.type for c in rs.composites}
    assert types == {"CONVOY", "PICKUP", "DROPOFF", "RENDEZVOUS", "ESCORT", "GROUP"}
    # the default rule set (a plain `iu-tracks extract`) recognises the same composites
    assert R.load_rules().composites == rs.composites
    grp = next(c for c in rs.composites if c.type == "GROUP")
    assert grp.symmetric and grp.role_classes("p1") == ("person",) and [e.type for e in grp.events] == ["ALONGSIDE"]
    conv = next(c for c in rs.composites if c.type == "CONVOY")
    assert conv.kind == "chain" and conv.min_members == 3 and conv.classes == ("vehicle",)
    esc = next(c for c in rs.composites if c.type == "ESCORT")
    assert esc.require == 5 and len(esc.constraints) == 6 and [b.optional for b in esc.events].count(True) == 1
    # the composites are part of the hash, and of the margin
    d = tomllib.loads((folder("events") / "sim.toml").read_text())
    d.pop("include")
    assert R.rules_from_dict(d).sha256 != rs.sha256
    assert rs.margin_s() >= 2 * max(c.window_s for c in rs.composites)


def _with(mutate):
    data = {"composite": copy.deepcopy(SHIPPED["composite"])}
    mutate(data["composite"])
    return data


@pytest.mark.parametrize("mutate, words", [
    (lambda c: c["PICKUP"].update(window_min=3), ["PICKUP", "unknown key 'window_min'"]),
    (lambda c: c["PICKUP"]["constraints"][0].update(relation="around"), ["constraints #1", "relation", "'around'"]),
    (lambda c: c["PICKUP"]["constraints"][1].update(b="car"), ["constraints #2", "b", "'car'"]),
    (lambda c: c["PICKUP"]["constraints"][0].update(tolerance_s=-1), ["tolerance_s", "-1"]),
    (lambda c: c["PICKUP"]["constraints"][0].update(tolerance_s="2 m"), ["tolerance_s", "not a duration"]),
    (lambda c: c["PICKUP"]["constraints"][1].pop("d_max_m"), ["near needs d_max_m"]),
    (lambda c: c["PICKUP"]["events"]["gone"].update(actor="driver"), ["events.gone actor", "'driver'"]),
    (lambda c: c["PICKUP"].update(track_b="nobody"), ["track_b"]),
    (lambda c: c["PICKUP"].update(interval=["gone.start", "lorry.end"]), ["interval"]),
    (lambda c: c["ESCORT"].update(require=7), ["require", "7 of 6"]),
    (lambda c: c["ESCORT"].update(interval=["f.start", "se.end"]), ["interval", "optional"]),
    (lambda c: c["CONVOY"].update(min_members=1), ["min_members"]),
    (lambda c: c["CONVOY"].update(roles={"a": []}), ["CONVOY", "'roles' is for kind = \"pattern\""]),
    (lambda c: c.update(STOP={"kind": "chain"}), ["STOP is a primitive event type"]),
    (lambda c: c.update(**{"convoy-2": {"kind": "chain"}}), ["a composite's name is a word"]),
    (lambda c: c["RENDEZVOUS"]["constraints"][2].update(min_s=30, max_s=10), ["min_s = 30", "max_s = 10"]),
])
def test_bad_definitions_name_the_key(mutate, words):
    with pytest.raises(ConfigError) as e:
        R.rules_from_dict(_with(mutate), source="x.toml")
    msg = str(e.value)
    assert "x.toml" in msg
    for w in words:
        assert w in msg, msg


def test_include_is_resolved_beside_the_rule_file(tmp_path):
    (tmp_path / "c.toml").write_text('[composite.CONVOY]\nkind = "chain"\nmin_members = 4\n')
    (tmp_path / "r.toml").write_text('include = ["c.toml"]\n')
    rs = R.load_rules(tmp_path / "r.toml")
    assert [c.min_members for c in rs.composites] == [4]
    (tmp_path / "bad.toml").write_text('include = ["c.toml", "missing.toml"]\n')
    with pytest.raises(ConfigError, match="missing.toml"):
        R.load_rules(tmp_path / "bad.toml")
    (tmp_path / "twice.toml").write_text('include = ["c.toml"]\n[composite.CONVOY]\nkind = "chain"\n')
    with pytest.raises(ConfigError, match="CONVOY is defined twice"):
        R.load_rules(tmp_path / "twice.toml")
    (tmp_path / "d.toml").write_text('[STOP]\nt_min_s = 3\n')
    (tmp_path / "inc_stop.toml").write_text('include = ["d.toml"]\n')
    with pytest.raises(ConfigError, match="only \\[composite"):
        R.load_rules(tmp_path / "inc_stop.toml")
