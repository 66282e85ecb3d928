"""DuckDB extensions from their pinned wheels: installed from the wheel's own file, never downloaded."""

from __future__ import annotations

import importlib
from pathlib import Path

import duckdb

from ..errors import MissingDependencyError

# extension as the wheel names it -> (pip package, name DuckDB loads it by)
EXTENSIONS = {
    "sqlite": ("duckdb-extension-sqlite", "sqlite_scanner"),
    "ducklake": ("duckdb-extension-ducklake", "ducklake"),
    "spatial": ("duckdb-extension-spatial", "spatial"),
    "postgres": ("duckdb-extension-postgres", "postgres_scanner"),
    "httpfs": ("duckdb-extension-httpfs", "httpfs"),
}
REQUIRED = ("sqlite", "ducklake", "spatial")


def extension_file(name: str) -> Path:
    """Path of the `.duckdb_extension` file shipped by the extension's wheel for this DuckDB."""
    package, _ = EXTENSIONS[name]
    try:
        mod = importlib.import_module(package.replace("-", "_"))
    except ImportError as exc:
        raise MissingDependencyError(
            f"the DuckDB extension {name!r} is not installed: pip install '{package}=={duckdb.__version__}'"
        ) from exc
    root = Path(mod.__file__).parent / "extensions"
    want = root / f"v{duckdb.__version__}" / f"{name}.duckdb_extension"
    if not want.is_file():
        found = sorted(p.parent.name for p in root.glob(f"*/{name}.duckdb_extension"))
        raise MissingDependencyError(
            f"{package} has no build for duckdb {duckdb.__version__} (it has {found or 'none'}): "
            f"pip install '{package}=={duckdb.__version__}'"
        )
    return want


def load(con: duckdb.DuckDBPyConnection, names=REQUIRED) -> None:
    """Install (from the wheel file, only when not installed already) and load `names` into `con`."""
    installed = {
        r[0]: r[1]
        for r in con.execute(
            "SELECT extension_name, installed FROM duckdb_extensions()"
        ).fetchall()
    }
    for name in names:
        _, load_name = EXTENSIONS[name]
        path = extension_file(name)
        if not installed.get(load_name):
            con.execute(f"INSTALL '{path}'")
        con.execute(f"LOAD {load_name}")
