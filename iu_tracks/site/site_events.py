"""Events on site tracks: the association done inside extract's one read of the observations.

`extract` on a store with more than one sensor (without `--per-sensor`) reads the observations of
its window once (with their image points), and from that one read:

1. averages them per (sensor track, whole second) and adds each second's georegistration
   covariance (`site_tracks.add_covariance`);
2. associates the tracks read whole (`worldlines.associate`); the links of the tracks read only in
   part or not at all are the stored ones (`site_track_links`), so a run that reads only the new
   data keeps the site tracks of the old; only the site tracks with a member in the read (or a
   member gone: re-linked or forgotten) are named and written again, the others stay as stored;
3. names the site tracks (connected groups of all links), and rewrites every observation onto its
   site track, its position moved onto the site track's fused state (covariance-weighted over the
   members seen in that second), so a position does not jump where a second camera joins or leaves;
4. gives the engine one track per site track (class, extent; sensor: its first member's).

Incremental: where a run changes the membership of a site track (a new track merges two, or
extends one), the run's window goes back to that site track's start, so its events are made again
under the new id. A re-run over the same data gives the same site tracks, ids and events.
"""

from __future__ import annotations

import dataclasses
import json
from datetime import datetime, timezone

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc

from ..store.schema import TABLES
from .site_tracks import _fingerprint, add_covariance, ensure_tables, site_track_rows
from .fusion import fused_cells
from .groups import connected_groups
from .worldlines import AssociationParams, associate

NS = 1_000_000_000
NEG, POS = np.iinfo(np.int64).min, np.iinfo(np.int64).max
LINK_COLUMNS = ["kind", "track_a", "track_b", "t0_s", "t1_s", "gap_s", "distance_m", "score"]
MEMBERSHIP_COLUMNS = ["track", "site_track_id", "site_t0_ns", "class", "sensor", "head"]  # stored_membership's


def isin(a, values) -> np.ndarray:
    """Whether each string of `a` (a Series, Index or array) is in `values` (any iterable of
    strings), by Arrow: pandas' isin of an Arrow-backed string column makes a Python scalar of
    every value looked for (a day's tracks: ~0.1 s a call)."""
    def arrow(x):
        x = x if isinstance(x, (pd.Series, pd.Index, np.ndarray)) else list(x)
        return pa.array(x, from_pandas=True).cast(pa.string())  # (an Arrow-backed column: no copy)

    if not len(a):
        return np.zeros(0, dtype=bool)
    vs = arrow(values)
    if not len(vs):
        return np.zeros(len(a), dtype=bool)
    return pc.is_in(arrow(a), value_set=vs).fill_null(False).to_numpy(zero_copy_only=False)


def site_rules(rules):
    """The rule set for site tracks: `[type2] same_sensor_only` is for sensor tracks (a mover seen
    by two cameras would pair with itself); site tracks are one per mover, so every pair is kept."""
    secs = tuple((n, dataclasses.replace(p, same_sensor_only=False)) if n == "type2" else (n, p)
                 for n, p in rules.sections)
    return dataclasses.replace(rules, sections=secs)


def per_second(obs: pd.DataFrame, sensor_of: pd.Series, cls_of: pd.Series) -> tuple[pd.DataFrame, np.ndarray]:
    """(sec, row): one row per (track, whole second) of `obs` (sorted by track, t), the mean smoothed
    position (raw where none), velocity and image point; `row[i]` is observation i's sec row."""
    t = obs["t_ns"].to_numpy(np.int64)
    s = t // NS
    code, names = pd.factorize(obs["track_id"])
    new = np.r_[True, (code[1:] != code[:-1]) | (s[1:] != s[:-1])] if len(t) else np.zeros(0, bool)
    row = np.cumsum(new) - 1
    start, k = np.flatnonzero(new), int(new.sum())  # each (track, second) is a run of rows

    size = np.diff(np.r_[start, len(t)])  # rows per (track, second)

    def mean(a):  # (no masked copies: a non-finite value adds 0.0, the same sums in the same order)
        a = np.asarray(a, dtype=float)
        if not len(a):
            return a
        ok = np.isfinite(a)
        if ok.all():  # (the usual case: the sums and counts without the masks)
            tot, n = np.bincount(row, weights=a, minlength=k), size
        else:
            tot = np.bincount(row, weights=np.where(ok, a, 0.0), minlength=k)
            n = np.add.reduceat(ok.astype(np.int64), start)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 0, tot / np.maximum(n, 1), np.nan)

    x = obs["x_smooth_m"].fillna(obs["x_m"]) if "x_smooth_m" in obs else obs["x_m"]
    y = obs["y_smooth_m"].fillna(obs["y_m"]) if "y_smooth_m" in obs else obs["y_m"]
    tcode = code[new]
    track = names[tcode]  # (the sensor and class looked up once per track, not per second)
    sec = pd.DataFrame({"track": track, "sensor": sensor_of.reindex(names).to_numpy()[tcode],
                        "cls": cls_of.reindex(names).fillna("unknown").to_numpy()[tcode], "s": s[new],
                        "x": mean(x), "y": mean(y), "vx": np.nan_to_num(mean(obs["vx_mps"])),
                        "vy": np.nan_to_num(mean(obs["vy_mps"])), "u": mean(obs["u_px"]), "v": mean(obs["v_px"])})
    return sec, row


def stored_links(con, of: list | None = None, since_ns: int = NEG) -> pd.DataFrame:
    """The stored links (of the site tracks `of`; None: all), those that end at or after
    `since_ns` (a site track's links end within it: `since_ns` its start less a second, whole
    seconds, lets the scan skip the older files)."""
    q = """SELECT kind, track_a, track_b, CAST(epoch(t_start) AS BIGINT) AS t0_s, CAST(epoch(t_end) AS BIGINT) AS t1_s,
               gap_s, distance_m, score FROM site_track_links"""
    if of is None:
        return con.execute(q).fetch_df()
    con.register("_of", pd.DataFrame({"site_track_id": pd.Series(of, dtype=object)}))
    when, args = ("", []) if since_ns == NEG else (" AND t_end >= ?", [_ts(since_ns)])
    try:
        return con.execute(q + " WHERE site_track_id IN (SELECT site_track_id FROM _of)" + when, args).fetch_df()
    finally:
        con.unregister("_of")


def stored_membership(con, since_ns: int = NEG) -> pd.DataFrame:
    """Per sensor track: its stored site track, that site track's start (ns), class and first
    member's sensor (`head`: the track is that first member); of the site tracks that end at or
    after `since_ns` only (NEG: all of them)."""
    where, args = ("", []) if since_ns == NEG else (" WHERE t_end >= ?", [_ts(since_ns)])
    return con.execute(f"""
        SELECT m.track_id AS track, site_track_id, epoch_ns(t_start) AS site_t0_ns, class,
               m.sensor AS sensor, k = 1 AS head
        FROM (SELECT site_track_id, t_start, class, unnest(members) AS m, generate_subscripts(members, 1) AS k
              FROM site_tracks{where})""", args).fetch_df()


def _ts(ns: int):
    from ..events.reads import ts_param

    return ts_param(ns)


@dataclasses.dataclass
class SiteView:
    """One association: sensor track -> site track, the engine's tracks and the rows to store.

    `rows` and `links` are those of the site tracks this association computed (`redo`: the
    stored site tracks they replace; None: all of them). A site track no member of which was
    read, none of whose members is gone, stays as stored."""

    site_of: pd.Series          # sensor (linked) track id -> site track id (every track near the read)
    tracks: pd.DataFrame        # engine TRACK_COLUMNS, one row per site track
    rows: pd.DataFrame          # site_tracks rows computed by this association
    links: pd.DataFrame         # their site_track_links rows (named by site track)
    sec: pd.DataFrame           # the per-second states of the read (with covariance)
    row: np.ndarray             # observation -> sec row
    redo: list | None = None    # stored site track ids replaced by `rows` (None: every one)
    old: pd.DataFrame | None = None  # the stored membership of the tracks in `rows`
    n_stored_read: int | None = 0  # stored site tracks read (those that reach the read's horizon; None: all)
    replaced: dict | None = None  # the counts of the stored rows `rows` and `links` replace (`redo`)

    def counts(self) -> dict:
        kinds = self.links["kind"].value_counts() if len(self.links) else {}
        return {"site_tracks": int(len(self.rows)), "multi_member": int((self.rows["n_members"] > 1).sum()),
                "overlaps": int(kinds.get("overlap", 0)), "handoffs": int(kinds.get("handoff", 0))}


def _redone(con, tracks: pd.DataFrame, read: set, horizon: int) -> tuple[set, list, pd.DataFrame, pd.DataFrame]:
    """What an association of the tracks in `read` recomputes: the tracks (those read, every
    member of a stored site track one of them is in, and tracks in no stored site track), the
    stored site tracks they replace (those, and any with a member that is gone: re-linked or
    forgotten), the stored membership of the site tracks that end at or after `horizon`, and of
    the redone ones. Only those are read: a site track with a member read, or one gone, ends
    there (the read reaches back a hand-off gap before every track it touches; a forgotten or a
    late ingest moves the window back to its data), and so does every track that is in no site
    track yet; the older ones stay as stored."""
    old = stored_membership(con, horizon)
    known = pd.Index(tracks["track_id"])
    gone = ~isin(old["track"], known)
    hit = old["site_track_id"][isin(old["track"], read) | gone].unique()
    redo = isin(old["site_track_id"], hit)
    near = known if horizon == NEG else pd.Index(tracks.loc[tracks["t_end_ns"].to_numpy() >= horizon, "track_id"])
    todo = set(read) | set(old.loc[redo & ~gone, "track"]) | set(near.difference(pd.Index(old["track"])))
    return todo, list(hit), old, old[redo]


def _kept_links(con, inside: set, todo: set, redo: pd.DataFrame | None, everything: bool):
    """The stored links still standing: those of the redone site tracks (`redo`: their stored
    membership; None: of all) between two tracks that are still there, not both read whole (those
    are associated again); none when `everything` was read whole. And the counts (`SiteView.counts`)
    of the stored site tracks and links the redone ones replace (None with `redo` None)."""
    replaced = None
    if redo is not None:
        size = redo.groupby("site_track_id", sort=False).size()
        replaced = {"site_tracks": int(len(size)), "multi_member": int((size > 1).sum()), "overlaps": 0, "handoffs": 0}
    if everything:
        return pd.DataFrame(columns=LINK_COLUMNS), replaced
    since = NEG if redo is None or redo.empty else int(redo["site_t0_ns"].min()) - NS
    old = stored_links(con, None if redo is None else list(size.index), since)  # (None: every stored link)
    if replaced is not None:
        kinds = old["kind"].value_counts()
        replaced.update(overlaps=int(kinds.get("overlap", 0)), handoffs=int(kinds.get("handoff", 0)))
    a, b = old["track_a"], old["track_b"]
    keep = ~(isin(a, inside) & isin(b, inside)) & isin(a, todo) & isin(b, todo)
    return old.loc[keep, LINK_COLUMNS], replaced


def associate_read(con, obs: pd.DataFrame, tracks: pd.DataFrame, read_lo: int, read_hi: int,
                   params: AssociationParams, models: dict | None = None) -> SiteView:
    """Associate the tracks `obs` holds whole (read over [read_lo, read_hi]); every other link is
    the stored one. `tracks`: the sensor (linked) tracks (runner._read_tracks). Only the site
    tracks with a member in the read (or a member gone) are computed again (`_redone`); the
    others are the stored ones, unchanged. `models`: {sensor: model_json} (None: read here)."""
    by_id = tracks.set_index("track_id")
    sec, row = per_second(obs, by_id["sensor"], by_id["class"])
    sec = add_covariance(con, sec, params, models)
    whole = tracks[(tracks["t_start_ns"] >= read_lo) & ((read_hi == POS) | (tracks["t_end_ns"] <= read_hi))]
    inside = set(whole["track_id"])
    mine = sec if len(whole) == len(tracks) else sec[isin(sec["track"], inside)]  # (every track whole: all)
    if len(mine):
        _, new = associate(mine.drop(columns=["u", "v"]), params, membership=False)
    else:
        new = pd.DataFrame(columns=LINK_COLUMNS)
    horizon = NEG if read_lo == NEG else read_lo - int(params.max_gap_s * NS)  # the longest hand-off gap
    read = set(sec["track"].unique())  # (unique: one per track)
    if read_lo == NEG and len(inside) == len(read) == len(tracks):  # all read whole: every stored row replaced,
        todo, redo, old_all = read, [], pd.DataFrame(columns=MEMBERSHIP_COLUMNS)  # the stored ones not needed
        old, n_stored = old_all, None  # (their count: write's DELETE gives it)
    else:
        todo, redo, old_all, old = _redone(con, tracks, read, horizon)
        n_stored = int(old_all["site_track_id"].nunique())
    everything = len(todo) == len(tracks)  # every track computed again: every stored row replaced
    kept, replaced = _kept_links(con, inside, todo, None if everything else old, len(inside) == len(tracks))
    links = pd.concat([x for x in (new[LINK_COLUMNS], kept) if len(x)] or [new[LINK_COLUMNS]], ignore_index=True)
    part = tracks[isin(tracks["track_id"], todo)]
    idx = pd.Index(part["track_id"])
    mem = pd.DataFrame({"track": idx, "sensor": part["sensor"].to_numpy(), "cls": part["class"].to_numpy(),
                        "g": connected_groups(idx, links)})
    rows, lk = site_track_rows(mem, links, _intervals(part))
    site_of = pd.Series(np.repeat(rows["site_track_id"].to_numpy(), rows["n_members"].to_numpy()),
                        index=[m["track_id"] for ms in rows["members"] for m in ms])
    if not everything:  # the site tracks kept as stored (those that reach the horizon)
        rest = old_all[~isin(old_all["site_track_id"], redo)]
        site_of = pd.concat([site_of, pd.Series(rest["site_track_id"].to_numpy(), index=rest["track"].to_numpy())])
    kept = None if everything else old_all[~isin(old_all["site_track_id"], redo)]
    eng = _engine_tracks(tracks, site_of, rows, kept)
    return SiteView(site_of=site_of, tracks=eng, rows=rows, links=lk, sec=sec, row=row,
                    redo=None if everything else redo, old=old, n_stored_read=n_stored,
                    replaced=replaced)


def _intervals(tracks: pd.DataFrame) -> pd.DataFrame:
    """`site_tracks._track_intervals` of these (runner._read_tracks) tracks, from their columns."""
    t0, t1 = tracks["t_start_ns"].to_numpy(np.int64), tracks["t_end_ns"].to_numpy(np.int64)
    return pd.DataFrame({"track": tracks["track_id"].to_numpy(), "sensor": tracks["sensor"].to_numpy(),
                         "t_start": pd.to_datetime(t0, utc=True).as_unit("us"),
                         "t_end": pd.to_datetime(t1, utc=True).as_unit("us"), "first_ns": t0})


def _engine_tracks(tracks: pd.DataFrame, site_of: pd.Series, rows: pd.DataFrame, kept) -> pd.DataFrame:
    """The engine's tracks, one per site track (computed, or `kept`: the stored membership of
    those kept as stored): class, its first member's sensor and the extent of its members,
    sorted by id. The site tracks are those of `site_of` (every track it maps)."""
    pos = pd.Index(site_of.index).get_indexer(tracks["track_id"])  # each track's row in site_of (-1: none)
    on = pos >= 0
    code, names = pd.factorize(site_of.to_numpy()[pos[on]])  # the site tracks' extents by integer codes
    lo, hi = np.full(len(names), POS), np.full(len(names), NEG)
    np.minimum.at(lo, code, tracks["t_start_ns"].to_numpy(np.int64)[on])
    np.maximum.at(hi, code, tracks["t_end_ns"].to_numpy(np.int64)[on])
    head = pd.DataFrame({"site_track_id": rows["site_track_id"].to_numpy(),
                         "sensor": [ms[0]["sensor"] for ms in rows["members"]], "class": rows["class"].to_numpy()})
    if kept is not None:
        kept = kept.loc[kept["head"].to_numpy(bool), ["site_track_id", "sensor", "class"]]
        head = pd.concat([x for x in (head, kept) if len(x)] or [head], ignore_index=True)
    sid = head["site_track_id"].to_numpy()
    at = pd.Index(names).get_indexer(sid)  # (every site track has a member in `tracks`)
    eng = pd.DataFrame({"track_id": sid, "sensor": head["sensor"].to_numpy(), "class": head["class"].to_numpy(),
                        "t_start_ns": lo[at], "t_end_ns": hi[at]})
    return eng.sort_values("track_id", kind="stable").reset_index(drop=True)


def changed_start(con, view: SiteView) -> int:
    """The earliest start (ns) of a site track, old or new, whose membership this association
    changed (POS when none did). Only the computed site tracks can have changed."""
    old = stored_membership(con) if view.old is None else view.old
    mine = set(view.rows["site_track_id"])
    new = view.site_of[isin(view.site_of, mine)].rename("new").rename_axis("track").reset_index()
    m = new.merge(old, on="track", how="outer")
    diff = m[m["new"] != m["site_track_id"]]
    if diff.empty:
        return POS
    t0 = view.tracks.set_index("track_id")["t_start_ns"]
    t_new = t0.reindex(diff["new"].dropna().unique()).dropna()
    cands = [int(t_new.min())] if len(t_new) else []
    if diff["site_t0_ns"].notna().any():
        cands.append(int(diff["site_t0_ns"].min()))
    return min(cands) if cands else POS


def fuse(obs: pd.DataFrame, view: SiteView) -> pd.DataFrame:
    """The observations on their site tracks, sorted by (track_id, t_ns): where a site track has
    more than one member in a second, each member's positions move by (fused - member mean) of
    that second, so every member lies on the fused state."""
    sec = view.sec
    tcode, uniq = pd.factorize(sec["track"])  # per track, not per row: the maps and the sort key
    site_u = pd.Index(uniq).map(view.site_of)
    scode, snames = pd.factorize(site_u, sort=True)  # site code per track, in site id order
    size = np.bincount(scode[scode >= 0], minlength=len(snames))
    code = scode[tcode]
    dx = np.zeros(len(sec))
    dy = np.zeros(len(sec))
    multi = np.flatnonzero((code >= 0) & (size[code] > 1))  # a site track of one member read is its own state
    if len(multi):
        part = sec.iloc[multi]
        cell, _, (fx, fy, *_, n) = fused_cells(code[multi], part["s"].to_numpy(), part["x"], part["y"],
                                               part["cxx"], part["cxy"], part["cyy"])
        on = cell >= 0
        on[on] = n[cell[on]] > 1
        i = multi[on]
        dx[i] = fx[cell[on]] - sec["x"].to_numpy()[i]
        dy[i] = fy[cell[on]] - sec["y"].to_numpy()[i]
    key = code[view.row]  # observation i's track is sec row row[i]'s
    order = _site_order(key, obs["t_ns"].to_numpy(np.int64))
    ro = view.row[order]
    dx, dy = dx[ro], dy[ro]  # each observation's move, gathered once for both of its columns
    move = {"x_m": dx, "x_smooth_m": dx, "y_m": dy, "y_smooth_m": dy}
    out = {}
    for c in obs.columns:  # each column taken once, in the new order
        if c in ("u_px", "v_px"):
            continue
        if c == "track_id":
            out[c] = pd.Index(snames).take(key[order])  # the ids' own dtype: no object array
            continue
        col = obs[c]
        v = col.to_numpy()[order] if isinstance(col.dtype, np.dtype) else col.array.take(order)
        out[c] = v + move[c] if c in move else v
    return pd.DataFrame(out, copy=False)


def _site_order(key: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The order of the rows by (key, t): one stable argsort of a combined int64 key (each
    track's rows are a sorted run already, which the merge sort takes as it is), or lexsort
    where the key would not fit."""
    if not len(t):
        return np.zeros(0, np.intp)
    t0, span = int(t.min()), int(t.max()) - int(t.min()) + 1
    if key.min() >= 0 and (int(key.max()) + 1) * span < 2 ** 62:
        return np.argsort(key.astype(np.int64) * span + (t - t0), kind="stable")
    return np.lexsort((t, key))


def read_bounds(tracks: pd.DataFrame, lo: int, hi: int, margin_ns: int, params: AssociationParams) -> tuple[int, int]:
    """What a site run reads for the window [lo, hi): the margins, and on the left back to the
    start of every track alive there (less a hand-off gap), so those tracks are read whole."""
    L = NEG if lo == NEG else lo - margin_ns
    R = POS if hi == POS else hi + margin_ns
    if L != NEG:
        alive = tracks[tracks["t_end_ns"] >= L]
        if len(alive):
            L = min(L, int(alive["t_start_ns"].min())) - int(params.max_gap_s * NS)
    return L, R


def write(con, view: SiteView, run_id: str, params: AssociationParams = AssociationParams(),
          snapshot: int | None = None) -> dict:
    """Store the view's site tracks and links (inside extract's transaction, after `plan` made
    the tables): they replace the stored site tracks they were computed for (`view.redo`; None:
    every one); the rest stay. `snapshot`: the DuckLake snapshot the run read (None: read here)."""
    n_stored = view.n_stored_read
    if view.redo is None:
        (n,) = con.execute("DELETE FROM site_tracks").fetchone()
        n_stored = int(n) if n_stored is None else n_stored
        con.execute("DELETE FROM site_track_links")
    elif view.redo:
        con.register("_redo", pd.DataFrame({"site_track_id": pd.Series(view.redo, dtype=object)}))
        for table in ("site_tracks", "site_track_links"):
            con.execute(f"DELETE FROM {table} WHERE site_track_id IN (SELECT site_track_id FROM _redo)")
        con.unregister("_redo")
    for table, df in (("site_tracks", view.rows), ("site_track_links", view.links)):
        if len(df):  # as Arrow: DuckDB reads the members' structs without looking at Python objects
            con.register("_site_rows", _arrow(df, table, run_id))
            con.execute(f"INSERT INTO {table} SELECT {', '.join(c for c, _, _ in TABLES[table])} FROM _site_rows")
            con.unregister("_site_rows")
    details = view.counts() if view.redo is None else _counts_after(con, view)
    now = datetime.now(timezone.utc)
    con.execute("INSERT INTO runs (run_id, kind, started, finished, status, command, details) "
                "VALUES (?, 'associate', ?, ?, 'ok', 'extract', ?)",
                ["associate-" + run_id, now, now, json.dumps({**details, "in_extract": True,
                                                         "recomputed": int(len(view.rows)),
                                                         "stored_read": n_stored,
                                                         "fingerprint": _fingerprint(con, params, snapshot)})])
    return details


def _arrow(df: pd.DataFrame, table: str, run_id: str) -> pa.Table:
    """The rows of a site table (its columns in order) as Arrow, column by column (pandas'
    from_pandas, and the links' times through pandas' to_datetime, cost more than the INSERT):
    the links' t_start and t_end from their whole seconds t0_s and t1_s."""
    us = pa.timestamp("us", tz="UTC")
    out = {}
    for c, _, _ in TABLES[table]:
        if c == "run_id":
            out[c] = pa.array([run_id] * len(df), pa.string())
        elif table == "site_track_links" and c in ("t_start", "t_end"):
            s = np.asarray(df["t0_s" if c == "t_start" else "t1_s"], dtype=np.int64)
            out[c] = pa.array(s * 1_000_000, pa.int64()).cast(us)
        else:
            out[c] = pa.array(df[c], from_pandas=True)
    return pa.table(out)


def _counts_after(con, view: SiteView) -> dict:
    """The store's counts after `write`: the last association's, less those of the rows replaced,
    plus the view's (`stored_counts` where the last association recorded none)."""
    row = con.execute("SELECT details FROM runs WHERE kind = 'associate' ORDER BY started DESC LIMIT 1").fetchone()
    last = json.loads(row[0]) if row and row[0] else {}
    keys = ("site_tracks", "multi_member", "overlaps", "handoffs")
    if view.replaced is None or not all(isinstance(last.get(k), int) for k in keys):
        return stored_counts(con)
    new = view.counts()
    return {k: last[k] - view.replaced[k] + new[k] for k in keys}


def stored_counts(con) -> dict:
    """The stored site tracks' counts (as SiteView.counts)."""
    n, multi, over, hand = con.execute("""
        SELECT (SELECT count(*) FROM site_tracks), (SELECT count(*) FROM site_tracks WHERE n_members > 1),
               (SELECT count(*) FROM site_track_links WHERE kind = 'overlap'),
               (SELECT count(*) FROM site_track_links WHERE kind = 'handoff')""").fetchone()
    return {"site_tracks": int(n), "multi_member": int(multi), "overlaps": int(over), "handoffs": int(hand)}


def plan(con, tracks: pd.DataFrame, lo: int, hi: int, margin_ns: int, incremental: bool, read,
         params: AssociationParams = AssociationParams(), models: dict | None = None):
    """The site run of the window [lo, hi): (lo, view, reader). `read(L, R)` reads the observations
    (with u_px, v_px) once; an incremental run whose association changes a site track that began
    before lo moves lo back to it and reads again (at most a few times, then from the start).
    `reader(L, R)` gives the fused observations of [L, R] on site tracks (a read beyond the first
    is read and fused again, with the same site tracks). `models`: {sensor: model_json} of the
    store's sensors where the caller read them (None: read here)."""
    ensure_tables(con)
    for attempt in range(4):
        L, R = read_bounds(tracks, lo, hi, margin_ns, params)
        obs = read(L, R)
        view = associate_read(con, obs, tracks, L, R, params, models)
        if not incremental or lo == NEG:
            break
        c = changed_start(con, view)
        if c >= lo:
            break
        lo = c if attempt < 2 else NEG
    fused = fuse(obs, view)
    t = fused["t_ns"].to_numpy(np.int64)

    def reader(a: int, b: int) -> pd.DataFrame:
        if a >= L and b <= R:
            return fused[(t >= a) & (t <= b)].reset_index(drop=True)
        more = read(a, b)
        sec, row = per_second(more, tracks.set_index("track_id")["sensor"], tracks.set_index("track_id")["class"])
        return fuse(more, dataclasses.replace(view, sec=add_covariance(con, sec, params, models), row=row))

    return lo, view, reader


def site_labels_sql(con) -> str:
    """A WITH item `lab` (member, site_track_id, label_after_ns) for the replay's one label per
    mover on the ground plane: a member track carries its site track's id only after every earlier
    member (in order of first appearance) has ended (NULL: from its start), so in an overlap only
    the first member is labelled. Empty on a store without site tracks."""
    has = con.execute("SELECT count(*) FROM duckdb_tables() WHERE table_name = 'site_tracks'").fetchone()[0]
    if not has:
        return ("lab AS (SELECT NULL::VARCHAR AS member, NULL::VARCHAR AS site_track_id, "
                "NULL::BIGINT AS label_after_ns WHERE false)")
    return ("lab AS (SELECT m.track_id AS member, site_track_id, max(epoch_ns(m.t_end)) OVER ("
            "PARTITION BY site_track_id ORDER BY k ROWS BETWEEN UNBOUNDED PRECEDING AND 1 PRECEDING) AS label_after_ns "
            "FROM (SELECT site_track_id, unnest(members) AS m, generate_subscripts(members, 1) AS k FROM site_tracks))")
