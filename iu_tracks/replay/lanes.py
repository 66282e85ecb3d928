"""Packing intervals into few lanes: the timeline's bars and the cameras' chip slots.

The viewer slows with thousands of entities, so tracks and events are not one entity each:
intervals that never overlap share a lane (an entity), and the number of lanes is the most
intervals open at once. Greedy by start time with a heap of lane end times is optimal (interval
graph colouring); the loop is over tracks or events, never over observations.
"""

from __future__ import annotations

import heapq

import numpy as np


def pack(start_ns: np.ndarray, end_ns: np.ndarray, max_lanes: int | None = None) -> np.ndarray:
    """Lane index per interval [start, end] (int64), -1 where `max_lanes` lanes were all busy.

    Two intervals share a lane only if one ends strictly before the other starts, so a lane's
    reset at an interval's end never coincides with the next interval's start.
    """
    start_ns = np.asarray(start_ns, dtype=np.int64)
    end_ns = np.asarray(end_ns, dtype=np.int64)
    if start_ns.shape != end_ns.shape:
        raise ValueError(f"start and end differ in shape: {start_ns.shape} vs {end_ns.shape}")
    if np.any(end_ns < start_ns):
        i = int(np.flatnonzero(end_ns < start_ns)[0])
        raise ValueError(f"interval {i} ends ({end_ns[i]}) before it starts ({start_ns[i]})")
    lane = np.full(len(start_ns), -1, dtype=np.int64)
    order = np.lexsort((end_ns, start_ns))
    busy: list[tuple[int, int]] = []  # (end_ns, lane) of open lanes
    free: list[int] = []  # lanes whose last interval has ended, smallest first
    n_lanes = 0
    for i in order.tolist():
        s = int(start_ns[i])
        while busy and busy[0][0] < s:
            heapq.heappush(free, heapq.heappop(busy)[1])
        if free:
            k = heapq.heappop(free)
        elif max_lanes is None or n_lanes < max_lanes:
            k = n_lanes
            n_lanes += 1
        else:
            continue
        lane[i] = k
        heapq.heappush(busy, (int(end_ns[i]), k))
    return lane
