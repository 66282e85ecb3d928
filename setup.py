"""Packaging beyond what pyproject.toml can say: the user-editable top-level folders (ingest/,
events/, replay/, queries/) ship inside the wheel as iu_tracks/_shipped/<folder>."""

from setuptools import find_packages, setup

SHIPPED = {f"iu_tracks._shipped.{name}": name for name in ("ingest", "events", "replay", "queries")}

setup(
    packages=find_packages(include=["iu_tracks", "iu_tracks.*"]) + list(SHIPPED),
    package_dir={"": ".", **SHIPPED},
    package_data={pkg: ["*.toml", "*.sql", "*.md"] for pkg in SHIPPED},
)
