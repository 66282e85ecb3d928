"""A graph of coordinate systems: find, compose and cache the path between any two."""

from __future__ import annotations

import threading
from collections import deque

from iu_tracks.errors import GeometryError, InputError
from iu_tracks.geo.transform import Identity, Transform


class TransformGraph:
    """Coordinate systems as nodes, transforms (and their inverses) as edges.

    `path(a, b)` composes the shortest chain of edges from `a` to `b` (fewest steps) and caches
    it: a second call for the same pair is one dict look-up and no search (`searches` counts the
    searches actually run). Adding a transform clears the cache.
    """

    def __init__(self, transforms: list[Transform] | tuple[Transform, ...] = ()) -> None:
        self._edges: dict[str, dict[str, Transform]] = {}
        self._cache: dict[tuple[str, str], Transform] = {}
        self._lock = threading.Lock()
        self.searches = 0
        for t in transforms:
            self.add(t)

    def add(self, transform: Transform) -> None:
        """Register `transform` (source -> target) and its inverse; replaces an edge of that pair."""
        if not isinstance(transform, Transform):
            raise InputError(f"TransformGraph.add: expected a Transform, got {type(transform).__name__}")
        if transform.source == transform.target:
            raise GeometryError(f"TransformGraph.add: {transform.name} maps a system to itself")
        inv = transform.inverse()
        with self._lock:
            self._edges.setdefault(transform.source, {})[transform.target] = transform
            self._edges.setdefault(inv.source, {})[inv.target] = inv
            self._cache.clear()

    @property
    def systems(self) -> frozenset[str]:
        """Every coordinate system named by an edge."""
        return frozenset(self._edges)

    def path(self, source: str, target: str) -> Transform:
        """The composed transform from `source` to `target` (cached)."""
        key = (source, target)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        with self._lock:
            hit = self._cache.get(key)
            if hit is not None:
                return hit
            self.searches += 1
            result = self._search(source, target)
            self._cache[key] = result
            return result

    def _search(self, source: str, target: str) -> Transform:
        for name in (source, target):
            if name not in self._edges:
                known = ", ".join(sorted(self._edges)) or "none"
                raise GeometryError(f"TransformGraph: unknown coordinate system {name!r} (known: {known})")
        if source == target:
            dim = next(iter(self._edges[source].values())).dim_in
            return Identity(source, target, dim)
        prev: dict[str, str] = {source: source}
        queue = deque([source])
        while queue:
            node = queue.popleft()
            if node == target:
                break
            for nxt in self._edges[node]:
                if nxt not in prev:
                    prev[nxt] = node
                    queue.append(nxt)
        if target not in prev:
            raise GeometryError(f"TransformGraph: no path from {source!r} to {target!r}")
        hops = [target]
        while hops[-1] != source:
            hops.append(prev[hops[-1]])
        hops.reverse()
        steps = [self._edges[a][b] for a, b in zip(hops[:-1], hops[1:], strict=True)]
        composed = steps[0]
        for step in steps[1:]:
            composed = composed.then(step)  # checks names and dimensions at every joint
        return composed

    def __contains__(self, system: str) -> bool:
        return system in self._edges
