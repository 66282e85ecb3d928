"""iu-tracks explain STORE EVENT_ID: why a composite event was recognised."""

from __future__ import annotations

import json
from pathlib import Path

from ._util import command_parser, iso_from_ns


def register(sub):
    p = command_parser(
        sub, "explain", "the tree of a composite event: its bound events, constraints and score",
        "iu-tracks explain /data/site1 3f2a9c...",
        description="Print a stored event and, for a composite, each supporting primitive event (label, id, "
        "type, interval, actors, object), each constraint and absence and whether it held, and the score. "
        "An id prefix is enough when it names one event.")
    p.add_argument("store", type=Path, help="the store directory")
    p.add_argument("event_id", help="the event's id (as `iu-tracks events` lists it), or a unique prefix")
    p.add_argument("--json", action="store_true", help="print the tree as JSON")
    return p


_COLS = ("event_id, type, epoch_ns(t_start) AS t0, epoch_ns(t_end) AS t1, track_a, track_b, object, members, "
         "attrs, score")


def _rows(con, where: str, params) -> list[dict]:
    cur = con.execute(f"SELECT {_COLS} FROM events WHERE {where} ORDER BY t_start, event_id", params)
    names = [d[0] for d in cur.description]
    return [dict(zip(names, r)) for r in cur.fetchall()]


def _node(r: dict, label=None) -> dict:
    attrs = r["attrs"] if isinstance(r["attrs"], dict) else json.loads(r["attrs"] or "{}")
    return {"label": label, "event_id": r["event_id"], "type": r["type"], "t_start": iso_from_ns(r["t0"]),
            "t_end": iso_from_ns(r["t1"]), "actors": list(r["members"] or []), "object": r["object"],
            "score": float(r["score"]), "attrs": attrs}


def tree(con, event_id: str) -> dict:
    """The event and, for a composite, its supporting events and constraints."""
    from ..replay.source import event_id_of

    root = _node(_rows(con, "event_id = ?", [event_id_of(con, event_id)])[0])
    a = root["attrs"]
    sup, labels = a.get("support") or [], a.get("support_labels") or [None] * len(a.get("support") or [])
    if sup:
        found = {}
        for r in _rows(con, "list_contains(?, split_part(event_id, '-', 1)) OR list_contains(?, event_id)", [sup, sup]):
            found.setdefault(r["event_id"].split("-")[0], r)
        root["bound"] = [_node(found[s], lab) if s in found else {"label": lab, "event_id": s, "missing": True}
                         for s, lab in zip(sup, labels)]
    if "constraints" in a:
        root["constraints"] = [{"constraint": k, "held": bool(v)} for k, v in a["constraints"].items()]
    if a.get("roles"):
        root["roles"] = _roles(a["roles"], root["actors"])
    return root


def _roles(roles: list, actors: list) -> dict:
    """Role -> its actor, or its actors in order when the role repeats (a CONVOY's followers)."""
    by: dict[str, list] = {}
    for role, actor in zip(roles, actors):
        by.setdefault(role, []).append(actor)
    return {k: v[0] if len(v) == 1 else v for k, v in by.items()}


def format_tree(t: dict) -> str:
    head = f"{t['type']} {t['event_id']}  {t['t_start']} .. {t['t_end']}  score {t['score']:.2f}"
    lines = [head]
    if t.get("roles"):
        lines.append("  roles: " + ", ".join(f"{k} = {v}" if isinstance(v, str) else f"{k} = {', '.join(v)}"
                                             for k, v in t["roles"].items()))
    else:
        lines.append("  actors: " + ", ".join(t["actors"]))
    lines.append(f"  object: {t['object'] or '-'}")
    items = [("event", b) for b in t.get("bound", [])] + [("constraint", c) for c in t.get("constraints", [])]
    for i, (kind, x) in enumerate(items):
        branch = "└─" if i == len(items) - 1 else "├─"
        label = f"{x['label']}: " if kind == "event" and x.get("label") else ""  # a chain's links have none
        if kind == "event" and x.get("missing"):
            lines.append(f"  {branch} {label}{x['event_id']} (not in the store any more)")
        elif kind == "event":
            obj = f" @ {x['object']}" if x["object"] else ""
            lines.append(f"  {branch} {label}{x['type']} {x['event_id']}  {x['t_start']} .. "
                         f"{x['t_end']}  {', '.join(x['actors'])}{obj}")
        else:
            lines.append(f"  {branch} {x['constraint']}: {'held' if x['held'] else 'did not hold'}")
    if len(lines) == 3 and not items:
        lines.append("  (a primitive event: no bound events)")
    return "\n".join(lines)


def run(args) -> int:
    from ..store import connect

    con = connect(args.store, read_only=True)
    try:
        t = tree(con, args.event_id)
    finally:
        con.close()
    print(json.dumps(t, indent=1, default=str) if args.json else format_tree(t))
    return 0
