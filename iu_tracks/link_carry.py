"""A chain's end state carried through a short fragment, so the chain can be linked on.

A fragment of one measurement has no velocity of its own (``link_summaries``: its end state is
NaN, so it can only be a successor), and one of a few measurements a velocity too uncertain to
bridge a gap. At low frame rates a tracker that re-acquires a mover for one frame between two
gaps makes such fragments inside a mover's chain (5 Hz, 30 % dropout: a car's 15 s seen as 15 s,
one frame, then 8 s), and the chain stopped there. Once a link a -> b is chosen, b's end state
can be had from a's: a's end state and covariance are predicted to b's end with the constant-
velocity model (F P F' + Q, the process noise the gate uses), then updated with b's measured end
position (a Kalman step, b's position variance as the measurement's). Where that is better
determined than b's own end velocity (or b has none), it becomes b's end state and b is offered
again, in a second round of the assignment, to the starts no one has claimed. A plain function
of arrays; ``link_fragments`` calls it.
"""

from __future__ import annotations

import numpy as np

_NS_PER_S = 1e9


def carried_ends(a: np.ndarray, b: np.ndarray, t_end: np.ndarray, end: np.ndarray, cov: np.ndarray,
                 end_var: np.ndarray, q: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """(state [m, 4], covariance [m, 4, 4]) at b's end for the chosen links (a, b): a's end state
    (x, y, vx, vy) and covariance `cov[a]` predicted over t_end[b] - t_end[a] with white-
    acceleration noise `q` (m^2/s^3, a number or one per link; axes independent), then updated
    with b's end position end[b, :2] of variance `end_var[b]` per axis."""
    m = a.size
    tau = (t_end[b] - t_end[a]) / _NS_PER_S
    F = np.broadcast_to(np.eye(4), (m, 4, 4)).copy()
    F[:, 0, 2] = F[:, 1, 3] = tau
    q = np.broadcast_to(np.asarray(q, dtype=np.float64), (m,))
    Q = np.zeros((m, 4, 4))
    for p, v in ((0, 2), (1, 3)):
        Q[:, p, p] = q * tau ** 3 / 3.0
        Q[:, p, v] = Q[:, v, p] = q * tau ** 2 / 2.0
        Q[:, v, v] = q * tau
    x = np.einsum("mij,mj->mi", F, end[a])
    P = F @ cov[a] @ np.swapaxes(F, 1, 2) + Q
    S = P[:, :2, :2] + end_var[b][:, None, None] * np.eye(2)
    K = P[:, :, :2] @ np.linalg.inv(S)          # [m, 4, 2]
    x = x + np.einsum("mij,mj->mi", K, end[b, :2] - x[:, :2])
    P = P - K @ P[:, :2, :]
    P = (P + np.swapaxes(P, 1, 2)) / 2.0
    return x, P


def better(cov_own: np.ndarray, cov_carried: np.ndarray, own_ok: np.ndarray) -> np.ndarray:
    """True where the carried end state is to replace the fragment's own: it has none, or its
    velocity variance (the trace of the velocity block) is the larger."""
    own = cov_own[:, 2, 2] + cov_own[:, 3, 3]
    carried = cov_carried[:, 2, 2] + cov_carried[:, 3, 3]
    with np.errstate(invalid="ignore"):
        return ~own_ok | ~(own <= carried)
