"""Extraction on a Dask cluster: the run's windows split into time slices, one task each.

Each task opens the store read-only on its worker (DuckLake: it reads the Parquet files
directly), extracts the events its partition owns with the same margins as a local run, and
returns them as an Arrow table; the run gathers them and commits once, in the process that holds
the writer lock. Dask is an optional dependency (`pip install 'dask[distributed]'`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import pandas as pd
import pyarrow as pa

from ..errors import MissingDependencyError, UsageError
from .partitions import NEG, NS, POS, partitions  # noqa: F401 (the Dask tasks' time slices)



def _dask():
    try:
        import distributed
    except ImportError:
        raise MissingDependencyError("the dask executor needs dask: pip install 'iu-tracks[dask]' (from a checkout: "
                                     "pip install '.[dask]'; or pip install 'dask[distributed]')") from None
    return distributed


@dataclass(frozen=True)
class DaskExecutor:
    """Where and how to run: a scheduler address, or a LocalCluster of `workers` processes."""

    scheduler: str | None = None
    workers: int = 2
    partition_s: float = 3600.0  # length of a time partition, seconds

    def __post_init__(self):
        if self.scheduler is None and self.workers < 1:
            raise UsageError(f"--workers {self.workers}: expected at least 1")
        if not self.partition_s > 0:
            raise UsageError(f"partition length {self.partition_s} s: expected > 0")

    def client(self):
        d = _dask()
        if self.scheduler:
            return d.Client(self.scheduler), None
        import logging

        for name in ("distributed", "bokeh", "tornado"):
            logging.getLogger(name).setLevel(logging.ERROR)
        # the workers' logs at CRITICAL: a worker's heartbeat that meets the scheduler already closed
        # at the end logs an ERROR with a traceback after a run that succeeded (seen at load 5); a
        # task that fails raises in `gather`, and a worker lost is the scheduler's KilledWorker
        cluster = d.LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                 dashboard_address=None, silence_logs=logging.CRITICAL)
        return d.Client(cluster), cluster


STRING_COLUMNS = ("type", "track_a", "track_b", "object")


def events_to_arrow(ev: pd.DataFrame) -> pa.Table:
    """The engine's events as Arrow: attrs as JSON text, missing actors/objects as nulls."""
    cols = {}
    for c in ev.columns:
        if c in STRING_COLUMNS:
            cols[c] = pa.array([v if isinstance(v, str) else None for v in ev[c]], pa.string())
        elif c == "attrs":
            cols[c] = pa.array([json.dumps(a, sort_keys=True) for a in ev[c]], pa.string())
        elif c == "members":
            cols[c] = pa.array([list(m) for m in ev[c]], pa.list_(pa.string()))
        else:
            cols[c] = pa.array(ev[c].to_numpy())
    return pa.table(cols)


def events_from_arrow(t: pa.Table) -> pd.DataFrame:
    ev = t.to_pandas()
    for c in STRING_COLUMNS:  # as the engine makes them: None, not NaN, where there is none
        ev[c] = pd.Series(t.column(c).to_pylist(), dtype=object, index=ev.index)
    ev["attrs"] = [json.loads(a) for a in t.column("attrs").to_pylist()]
    ev["members"] = t.column("members").to_pylist()
    return ev


def _task(store, rules_path, part, tracks, objects, sensor_of, data_end):
    from ..store import connect
    from .rules import load_rules
    from .partitions import extract_windows
    from .reads import read_obs

    con = connect(store, read_only=True)
    try:  # a worker's share of the machine: DuckDB's default (every core) oversubscribes it
        from distributed import get_worker

        con.execute(f"SET threads = {max(1, int(get_worker().state.nthreads))}")
    except (ImportError, ValueError):
        pass  # not on a worker (called directly)
    rules = load_rules(rules_path)
    ev, n = extract_windows(lambda lo, hi: read_obs(con, lo, hi), tracks, objects, rules, part, sensor_of, data_end)
    con.close()
    return events_to_arrow(ev), n


def dask_extract(executor: DaskExecutor, store, rules_path, windows, extents, tracks, objects, sensor_of, data_end):
    """Events of `windows`, computed on the cluster; the same events as a local run."""
    from . import engine

    parts = partitions(windows, extents, executor.partition_s)
    if not parts:
        return engine.empty_events(), 0
    client, cluster = executor.client()
    try:
        shared = client.scatter([tracks, objects, sensor_of], broadcast=True)
        futures = [client.submit(_task, str(store), rules_path, p, *shared, data_end, pure=False, retries=2)
                   for p in parts]
        results = client.gather(futures)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    tables = [t for t, _ in results if t.num_rows]
    n_obs = sum(n for _, n in results)
    if not tables:
        return engine.empty_events(), n_obs
    ev = events_from_arrow(pa.concat_tables(tables, promote_options="default"))
    return ev, n_obs
