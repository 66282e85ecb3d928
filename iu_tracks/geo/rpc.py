"""RPC00B rational polynomial sensor models (NITF STDI-0002 order), geodetic <-> image.

Normalised ground coordinates P = (lat - LAT_OFF) / LAT_SCALE, L = (lon - LONG_OFF) / LONG_SCALE,
H = (h - HEIGHT_OFF) / HEIGHT_SCALE (degrees, metres above the WGS84 ellipsoid) feed the 20 RPC00B
terms, in this order:
    1, L, P, H, LP, LH, PH, L^2, P^2, H^2, PLH, L^3, LP^2, LH^2, L^2P, P^3, PH^2, L^2H, P^2H, H^3
line = LINE_OFF + LINE_SCALE * (LINE_NUM . terms) / (LINE_DEN . terms), likewise sample.
Image points are (u, v) = (sample, line) pixels, integer pixel centres.

NaN rows (mask False): a point outside the valid box (|P|, |L| or |H| > 1 + box_margin; the
coefficients were fitted inside |.| <= 1 and extrapolate badly), a denominator within 1e-9 of
zero relative to the sum of its coefficients' magnitudes (its largest size on the unit box), or, for image -> ground, an iteration that does not
converge to 1e-6 px.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from iu_tracks.errors import GeometryError, InputError
from iu_tracks.geo._arrays import as_points, chunked
from iu_tracks.geo.transform import Transform

SCALAR_KEYS = (
    "LINE_OFF", "SAMP_OFF", "LAT_OFF", "LONG_OFF", "HEIGHT_OFF",
    "LINE_SCALE", "SAMP_SCALE", "LAT_SCALE", "LONG_SCALE", "HEIGHT_SCALE",
)
COEFF_KEYS = ("LINE_NUM_COEFF", "LINE_DEN_COEFF", "SAMP_NUM_COEFF", "SAMP_DEN_COEFF")
DEN_RELATIVE_TOL = 1e-9
_INV_ITERS = 30
_INV_TOL_PX = 1e-6


def rpc_terms(L: np.ndarray, P: np.ndarray, H: np.ndarray) -> np.ndarray:
    """(N, 20) RPC00B terms of normalised lon L, lat P, height H."""
    one = np.ones_like(L)
    return np.stack(
        [one, L, P, H, L * P, L * H, P * H, L * L, P * P, H * H, P * L * H, L**3, L * P * P, L * H * H,
         L * L * P, P**3, P * H * H, L * L * H, P * P * H, H**3],
        axis=1,
    )


def _terms_dl(L: np.ndarray, P: np.ndarray, H: np.ndarray) -> np.ndarray:
    z = np.zeros_like(L)
    one = np.ones_like(L)
    return np.stack(
        [z, one, z, z, P, H, z, 2 * L, z, z, P * H, 3 * L * L, P * P, H * H, 2 * L * P, z, z, 2 * L * H, z, z], axis=1
    )


def _terms_dp(L: np.ndarray, P: np.ndarray, H: np.ndarray) -> np.ndarray:
    z = np.zeros_like(L)
    one = np.ones_like(L)
    return np.stack(
        [z, z, one, z, L, z, H, z, 2 * P, z, L * H, z, 2 * L * P, z, L * L, 3 * P * P, H * H, z, 2 * P * H, z], axis=1
    )


@dataclass(frozen=True, eq=False)
class RpcModel:
    """An RPC00B model: offsets/scales (dict of the ten SCALAR_KEYS) and four (20,) coefficient sets."""

    offsets_scales: dict[str, float]
    line_num: np.ndarray
    line_den: np.ndarray
    samp_num: np.ndarray
    samp_den: np.ndarray
    box_margin: float = 0.1

    def __post_init__(self) -> None:
        vals = {}
        for k in SCALAR_KEYS:
            if k not in self.offsets_scales:
                raise InputError(f"RPC model: missing {k}")
            v = float(self.offsets_scales[k])
            if not np.isfinite(v):
                raise InputError(f"RPC model: {k}={v!r} is not finite")
            if k.endswith("_SCALE") and v == 0.0:
                raise InputError(f"RPC model: {k} is 0; scales must be non-zero")
            vals[k] = v
        object.__setattr__(self, "offsets_scales", vals)
        for name, key in zip(("line_num", "line_den", "samp_num", "samp_den"), COEFF_KEYS, strict=True):
            c = np.array(getattr(self, name), dtype=np.float64).reshape(-1)
            if c.shape != (20,) or not np.isfinite(c).all():
                raise InputError(f"RPC model: {key}_1..20 must be 20 finite numbers, got {c.tolist()}")
            c.flags.writeable = False
            object.__setattr__(self, name, c)
        if not (self.line_den.any() and self.samp_den.any()):
            raise GeometryError("RPC model: a denominator polynomial is identically zero")
        if not (np.isfinite(self.box_margin) and self.box_margin >= 0):
            raise InputError(f"RPC model: box_margin must be >= 0, got {self.box_margin!r}")

    def _get(self, k: str) -> float:
        return self.offsets_scales[k]

    def normalise(self, geo: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        g = self._get
        return (
            (geo[:, 1] - g("LONG_OFF")) / g("LONG_SCALE"),
            (geo[:, 0] - g("LAT_OFF")) / g("LAT_SCALE"),
            (geo[:, 2] - g("HEIGHT_OFF")) / g("HEIGHT_SCALE"),
        )

    def _in_box(self, L: np.ndarray, P: np.ndarray, H: np.ndarray) -> np.ndarray:
        lim = 1.0 + self.box_margin
        return (np.abs(L) <= lim) & (np.abs(P) <= lim) & (np.abs(H) <= lim)

    def _eval_norm(self, L: np.ndarray, P: np.ndarray, H: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(sample_n, line_n, ok) in normalised image units."""
        t = rpc_terms(L, P, H)
        ln, ld = t @ self.line_num, t @ self.line_den
        sn, sd = t @ self.samp_num, t @ self.samp_den
        # Compared with the denominator's largest size on the unit box (sum of |coefficients|).
        ok = (np.abs(ld) > DEN_RELATIVE_TOL * np.abs(self.line_den).sum()) & (
            np.abs(sd) > DEN_RELATIVE_TOL * np.abs(self.samp_den).sum()
        )
        with np.errstate(divide="ignore", invalid="ignore"):
            return sn / sd, ln / ld, ok

    def ground_to_image(self, geo: object) -> np.ndarray:
        """(N, 3) WGS84 (lat_deg, lon_deg, h_m) -> (N, 2) (sample, line) px; NaN rows per module doc."""
        p = as_points(geo, 3, "RPC ground_to_image input")
        g = self._get

        def block(q: np.ndarray, o: np.ndarray) -> None:
            L, P, H = self.normalise(q)
            s, ln, ok = self._eval_norm(L, P, H)
            o[:, 0] = s * g("SAMP_SCALE") + g("SAMP_OFF")
            o[:, 1] = ln * g("LINE_SCALE") + g("LINE_OFF")
            o[~(ok & self._in_box(L, P, H))] = np.nan

        return chunked(block, p, 2, rows=1 << 13)

    def image_to_ground(self, uv_px: object, h_m: object) -> np.ndarray:
        """(N, 2) (sample, line) px at ellipsoid heights h_m (scalar or (N,)) -> (N, 3) geodetic.

        Newton's method on (lat, lon) from the box centre; NaN rows per module doc.
        """
        uv = as_points(uv_px, 2, "RPC image_to_ground input")
        n = uv.shape[0]
        h = np.broadcast_to(np.asarray(h_m, dtype=np.float64), (n,))
        if np.isinf(h).any():
            raise InputError("RPC image_to_ground: heights must be finite (or NaN)")
        g = self._get
        tgt_s = (uv[:, 0] - g("SAMP_OFF")) / g("SAMP_SCALE")
        tgt_l = (uv[:, 1] - g("LINE_OFF")) / g("LINE_SCALE")
        H = (h - g("HEIGHT_OFF")) / g("HEIGHT_SCALE")
        L = np.zeros(n)
        P = np.zeros(n)
        tol_s = _INV_TOL_PX / abs(g("SAMP_SCALE"))
        tol_l = _INV_TOL_PX / abs(g("LINE_SCALE"))
        active = np.isfinite(tgt_s) & np.isfinite(tgt_l) & np.isfinite(H)
        done = np.zeros(n, dtype=bool)
        for _ in range(_INV_ITERS):
            idx = np.flatnonzero(active & ~done)
            if idx.size == 0:
                break
            Li, Pi, Hi = L[idx], P[idx], H[idx]
            t = rpc_terms(Li, Pi, Hi)
            tl = _terms_dl(Li, Pi, Hi)
            tp = _terms_dp(Li, Pi, Hi)
            ln, ld = t @ self.line_num, t @ self.line_den
            sn, sd = t @ self.samp_num, t @ self.samp_den
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                fs = sn / sd - tgt_s[idx]
                fl = ln / ld - tgt_l[idx]
                # quotient rule for d(num/den)
                ds_dl = (tl @ self.samp_num * sd - sn * (tl @ self.samp_den)) / (sd * sd)
                ds_dp = (tp @ self.samp_num * sd - sn * (tp @ self.samp_den)) / (sd * sd)
                dl_dl = (tl @ self.line_num * ld - ln * (tl @ self.line_den)) / (ld * ld)
                dl_dp = (tp @ self.line_num * ld - ln * (tp @ self.line_den)) / (ld * ld)
                det = ds_dl * dl_dp - ds_dp * dl_dl
                stepL = (dl_dp * fs - ds_dp * fl) / det
                stepP = (ds_dl * fl - dl_dl * fs) / det
            conv = (np.abs(fs) < tol_s) & (np.abs(fl) < tol_l)
            done[idx[conv]] = True
            # a step that leaves far outside the box is divergence, not a solution
            bad = ~np.isfinite(stepL) | ~np.isfinite(stepP) | (np.abs(Li) > 10.0) | (np.abs(Pi) > 10.0)
            active[idx[bad & ~conv]] = False
            upd = ~conv & ~bad
            L[idx[upd]] -= stepL[upd]
            P[idx[upd]] -= stepP[upd]
        out = np.column_stack([P * g("LAT_SCALE") + g("LAT_OFF"), L * g("LONG_SCALE") + g("LONG_OFF"), h])
        ok = done & self._in_box(L, P, H)
        # a converged point must also have sane denominators
        if ok.any():
            _, _, dok = self._eval_norm(L[ok], P[ok], H[ok])
            ok[np.flatnonzero(ok)[~dok]] = False
        out[~ok] = np.nan
        return out

    def height_range_m(self, margin: bool = True) -> tuple[float, float]:
        """Ellipsoid heights covered by the box: with the margin (what the model maps), or the
        fitted range |H| <= 1 (`margin=False`)."""
        g = self._get
        k = (1 + self.box_margin) if margin else 1.0
        a = g("HEIGHT_OFF") - k * abs(g("HEIGHT_SCALE"))
        b = g("HEIGHT_OFF") + k * abs(g("HEIGHT_SCALE"))
        return a, b

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"kind": "rpc", "box_margin": self.box_margin}
        d.update(self.offsets_scales)
        for name, key in zip(("line_num", "line_den", "samp_num", "samp_den"), COEFF_KEYS, strict=True):
            d[key] = getattr(self, name).tolist()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RpcModel:
        try:
            return cls(
                {k: d[k] for k in SCALAR_KEYS},
                d["LINE_NUM_COEFF"], d["LINE_DEN_COEFF"], d["SAMP_NUM_COEFF"], d["SAMP_DEN_COEFF"],
                float(d.get("box_margin", 0.1)),
            )
        except KeyError as exc:
            raise InputError(f"RPC dict: missing key {exc}") from None


def fit_rpc(geo: object, uv_px: object, *, box_margin: float = 0.1) -> tuple[RpcModel, np.ndarray]:
    """Least-squares RPC00B from (N, 3) geodetic points and their (N, 2) (sample, line) pixels.

    Offsets/scales come from the data's centre and half-range; the linearised problem
    num - x den = 0 (den_1 = 1) is solved with a small ridge for the 39 unknowns per axis.
    Returns the model and the per-point residual (N,) in pixels.
    """
    g = as_points(geo, 3, "fit_rpc ground points")
    uv = as_points(uv_px, 2, "fit_rpc image points")
    if g.shape[0] != uv.shape[0] or g.shape[0] < 39:
        raise InputError(f"fit_rpc: need >= 39 matching points, got {g.shape[0]} ground and {uv.shape[0]} image")

    def off_scale(v: np.ndarray) -> tuple[float, float]:
        lo, hi = float(v.min()), float(v.max())
        return (lo + hi) / 2, max((hi - lo) / 2, 1e-9)

    os_ = {}
    os_["LAT_OFF"], os_["LAT_SCALE"] = off_scale(g[:, 0])
    os_["LONG_OFF"], os_["LONG_SCALE"] = off_scale(g[:, 1])
    os_["HEIGHT_OFF"], os_["HEIGHT_SCALE"] = off_scale(g[:, 2])
    os_["SAMP_OFF"], os_["SAMP_SCALE"] = off_scale(uv[:, 0])
    os_["LINE_OFF"], os_["LINE_SCALE"] = off_scale(uv[:, 1])
    L = (g[:, 1] - os_["LONG_OFF"]) / os_["LONG_SCALE"]
    P = (g[:, 0] - os_["LAT_OFF"]) / os_["LAT_SCALE"]
    H = (g[:, 2] - os_["HEIGHT_OFF"]) / os_["HEIGHT_SCALE"]
    t = rpc_terms(L, P, H)
    coeffs = []
    for col, key in ((1, "LINE"), (0, "SAMP")):
        x = (uv[:, col] - os_[f"{key}_OFF"]) / os_[f"{key}_SCALE"]
        a = np.hstack([t, -x[:, None] * t[:, 1:]])
        ridge = 1e-12
        sol = np.linalg.solve(a.T @ a + ridge * np.eye(39), a.T @ x)
        coeffs.append((sol[:20], np.concatenate([[1.0], sol[20:]])))
    model = RpcModel(os_, coeffs[0][0], coeffs[0][1], coeffs[1][0], coeffs[1][1], box_margin)
    res = np.linalg.norm(model.ground_to_image(g) - uv, axis=1)
    return model, res


# --- transforms ----------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False, repr=False)
class RpcGroundToImage(Transform):
    """(N, 3) WGS84 (lat_deg, lon_deg, h_m) -> (N, 2) (sample, line) pixels."""

    model: RpcModel
    height_m: float = 0.0  # used by the inverse only
    source: str = "wgs84"
    target: str = "image"

    dim_in = 3  # type: ignore[assignment]
    dim_out = 2  # type: ignore[assignment]

    def _apply(self, points: np.ndarray) -> np.ndarray:
        return self.model.ground_to_image(points)

    def inverse(self) -> Transform:
        return RpcImageToGround(self.model, self.height_m, self.target, self.source)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "rpc_ground_to_image", "model": self.model.to_dict(), "height_m": self.height_m,
                "source": self.source, "target": self.target}


@dataclass(frozen=True, eq=False, repr=False)
class RpcImageToGround(Transform):
    """(N, 2) (sample, line) pixels -> (N, 3) WGS84 at the ellipsoid height `height_m`."""

    model: RpcModel
    height_m: float = 0.0
    source: str = "image"
    target: str = "wgs84"

    dim_in = 2  # type: ignore[assignment]
    dim_out = 3  # type: ignore[assignment]

    def _apply(self, points: np.ndarray) -> np.ndarray:
        return self.model.image_to_ground(points, self.height_m)

    def inverse(self) -> Transform:
        return RpcGroundToImage(self.model, self.height_m, self.target, self.source)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "rpc_image_to_ground", "model": self.model.to_dict(), "height_m": self.height_m,
                "source": self.source, "target": self.target}
