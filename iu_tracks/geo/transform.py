"""Transforms between coordinate systems: small frozen objects, vectorised, invertible, composable.

Every transform maps an (N, dim_in) float array to a new (N, dim_out) float64 array and never
writes to its input. A row that cannot be mapped (a homography point on or beyond the horizon, a
ray that misses the ground, an RPC point outside its box, a NaN input row) comes out as a row of
NaN; `apply_with_mask` returns the same array together with `ok`, a boolean (N,) mask that is
False exactly on those rows. No transform ever returns +-inf, and +-inf inputs are an InputError.

Composition: `a.then(b)` applies `a` and then `b` (a.target must be b.source); `b @ a` is the same
transform, written in the order of matrix products. Adjacent affine/projective steps are fused
into one matrix when that cannot change which rows are valid.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from iu_tracks.errors import GeometryError, InputError
from iu_tracks.geo._arrays import as_points, chunked, finite_rows

# A homogeneous w with |w| at or below this fraction of |h31 u| + |h32 v| + |h33| is "at the
# horizon": the division would amplify rounding error by more than 1e12, so the row is NaN.
W_RELATIVE_TOL = 1e-12
# Smallest singular value relative to the largest below which a matrix counts as singular.
SINGULAR_RCOND = 1e-12


class Transform(abc.ABC):
    """A map from coordinate system `source` to `target`, vectorised over rows of points."""

    source: str
    target: str

    @property
    @abc.abstractmethod
    def dim_in(self) -> int:
        """Number of coordinates per input point."""

    @property
    @abc.abstractmethod
    def dim_out(self) -> int:
        """Number of coordinates per output point."""

    @abc.abstractmethod
    def _apply(self, points: np.ndarray) -> np.ndarray:
        """Map checked float64 (N, dim_in) points to a new array; unmappable rows are NaN."""

    @abc.abstractmethod
    def inverse(self) -> Transform:
        """The transform from `target` back to `source`."""

    @abc.abstractmethod
    def to_dict(self) -> dict[str, Any]:
        """A JSON-able description (`kind` plus parameters) that `transform_from_dict` rebuilds."""

    def apply(self, points: object) -> np.ndarray:
        """Map (N, dim_in) points to a new (N, dim_out) float64 array; unmappable rows are NaN."""
        return self._apply(as_points(points, self.dim_in, f"{self.name} input"))

    def apply_with_mask(self, points: object) -> tuple[np.ndarray, np.ndarray]:
        """`apply`, plus `ok`: (N,) bool, False exactly on the NaN rows of the result."""
        out = self.apply(points)
        return out, finite_rows(out)

    def __call__(self, points: object) -> np.ndarray:
        return self.apply(points)

    @property
    def name(self) -> str:
        """`source->target`, used in error messages."""
        return f"{self.source}->{self.target}"

    def then(self, other: Transform) -> Transform:
        """The transform that applies `self` and then `other`."""
        if not isinstance(other, Transform):
            raise InputError(f"{self.name}.then: expected a Transform, got {type(other).__name__}")
        if self.target != other.source:
            raise GeometryError(
                f"cannot compose {self.name} then {other.name}: {self.target!r} is not {other.source!r}"
            )
        if self.dim_out != other.dim_in:
            raise GeometryError(
                f"cannot compose {self.name} ({self.dim_out}-d out) then {other.name} ({other.dim_in}-d in)"
            )
        return chain([self, other])

    def __matmul__(self, other: Transform) -> Transform:
        """`b @ a` applies `a` first, then `b` (matrix-product order)."""
        if not isinstance(other, Transform):
            return NotImplemented
        return other.then(self)

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name} ({self.dim_in}d->{self.dim_out}d)>"


def chain(steps: list[Transform]) -> Transform:
    """Compose `steps` in application order, flattening nested chains and fusing matrices."""
    flat: list[Transform] = []
    for step in steps:
        for sub in step.steps if isinstance(step, Chain) else (step,):
            if flat and isinstance(sub, Projective) and isinstance(flat[-1], Projective):
                fused = flat[-1].fuse(sub)
                if fused is not None:
                    flat[-1] = fused
                    continue
            flat.append(sub)
    if len(flat) == 1:
        return flat[0]
    return Chain(tuple(flat))


@dataclass(frozen=True, eq=False, repr=False)
class Chain(Transform):
    """Steps applied in order; built by `then`, `@` and `TransformGraph`."""

    steps: tuple[Transform, ...]
    source: str = field(init=False)
    target: str = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "source", self.steps[0].source)
        object.__setattr__(self, "target", self.steps[-1].target)

    @property
    def dim_in(self) -> int:
        return self.steps[0].dim_in

    @property
    def dim_out(self) -> int:
        return self.steps[-1].dim_out

    def _apply(self, points: np.ndarray) -> np.ndarray:
        out = points
        for step in self.steps:
            out = step._apply(out)
        return out

    def inverse(self) -> Transform:
        return Chain(tuple(step.inverse() for step in reversed(self.steps)))

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "chain", "steps": [step.to_dict() for step in self.steps]}


@dataclass(frozen=True, eq=False, repr=False)
class Identity(Transform):
    """Renames a system (two names for one frame): points are copied unchanged."""

    source: str
    target: str
    dim: int

    @property
    def dim_in(self) -> int:
        return self.dim

    @property
    def dim_out(self) -> int:
        return self.dim

    def _apply(self, points: np.ndarray) -> np.ndarray:
        return np.array(points, dtype=np.float64, copy=True)

    def inverse(self) -> Transform:
        return Identity(self.target, self.source, self.dim)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "identity", "source": self.source, "target": self.target, "dim": self.dim}


@dataclass(frozen=True, eq=False, repr=False)
class Projective(Transform):
    """x' = (M [x, 1])[:k] / w on k-d points: 3x3 homographies (k=2) and 4x4 matrices (k=3).

    `matrix` is stored scaled so that the valid side has w > 0 (see `homography`). When the last
    row is [0, ..., 0, 1] the map is affine, w is exactly 1 and no row is ever invalid.
    """

    matrix: np.ndarray
    source: str
    target: str

    @property
    def dim_in(self) -> int:
        return self.matrix.shape[0] - 1

    @property
    def dim_out(self) -> int:
        return self.matrix.shape[0] - 1

    @property
    def is_affine(self) -> bool:
        """True if the last row is [0, ..., 0, 1]: no horizon, every finite point maps."""
        return bool(np.all(self.matrix[-1, :-1] == 0.0) and self.matrix[-1, -1] == 1.0)

    def _apply(self, points: np.ndarray) -> np.ndarray:
        k = self.dim_in
        m = self.matrix
        lin = m[:k, :k].T.copy()  # contiguous for the BLAS product
        off = m[:k, k]
        # einsum, not @: BLAS on (n, 2) x (2, 2) is 3-10x slower and its threads spin on a busy box
        if self.is_affine:
            out = np.einsum("ij,jk->ik", points, lin)
            out += off
            return out
        wrow = m[k, :k]
        w0 = m[k, k]
        wabs = np.abs(wrow)

        def block(p: np.ndarray, o: np.ndarray) -> None:
            np.einsum("ij,jk->ik", p, lin, out=o)
            o += off
            w = np.einsum("ij,j->i", p, wrow)
            w += w0
            scale = np.einsum("ij,j->i", np.abs(p), wabs)
            scale += abs(w0)
            bad = w <= W_RELATIVE_TOL * scale
            o /= w[:, None]
            o[bad] = np.nan

        return chunked(block, points, k)

    def inverse(self) -> Transform:
        inv = np.linalg.inv(self.matrix)
        # inv(M) keeps w > 0 on the image of the valid side, because M^-1 (q w) = p with w > 0.
        return _projective(inv, self.target, self.source, check=False)

    def fuse(self, nxt: Projective) -> Projective | None:
        """One matrix for `self` then `nxt`, if that keeps the valid rows the same (one is affine)."""
        if self.dim_out != nxt.dim_in or not (self.is_affine or nxt.is_affine):
            return None
        return _projective(nxt.matrix @ self.matrix, self.source, nxt.target, check=False)

    def renamed(self, *, source: str | None = None, target: str | None = None) -> Projective:
        """The same map between systems with other names."""
        return Projective(self.matrix, source or self.source, target or self.target)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "projective", "matrix": self.matrix.tolist(), "source": self.source, "target": self.target}


def _check_matrix(values: object, size: int, what: str) -> np.ndarray:
    try:
        mat = np.array(values, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise GeometryError(f"{what}: expected a {size}x{size} matrix of numbers: {exc}") from None
    if mat.shape != (size, size):
        raise GeometryError(f"{what}: expected a {size}x{size} matrix, got shape {mat.shape}")
    if not np.isfinite(mat).all():
        raise GeometryError(f"{what}: every entry must be finite, got {mat.tolist()}")
    sv = np.linalg.svd(mat, compute_uv=False)
    if sv[0] == 0.0 or sv[-1] <= SINGULAR_RCOND * sv[0]:
        raise GeometryError(
            f"{what} is singular (singular values {sv.tolist()}, ratio below {SINGULAR_RCOND}): "
            f"it has no inverse, so it cannot be a change of coordinates: {mat.tolist()}"
        )
    return mat


def _projective(mat: np.ndarray, source: str, target: str, *, check: bool = True, what: str = "matrix") -> Projective:
    if check:
        mat = _check_matrix(mat, mat.shape[0], what)
    mat = np.array(mat, dtype=np.float64, copy=True)
    k = mat.shape[0] - 1
    if np.all(mat[k, :k] == 0.0) and mat[k, k] != 0.0:
        mat /= mat[k, k]  # exactly affine: make w == 1 so no row is ever masked
    mat.flags.writeable = False
    return Projective(mat, source, target)


def homography(
    H: object, *, source: str = "image", target: str = "ground", front_px: object | None = None
) -> Projective:
    """Image pixels (N, 2) -> ground plane (N, 2) metres (LVCS x east, y north) by a 3x3 matrix.

    The valid side of the horizon is where w = H[2] . (u, v, 1) > 0, as it is for a camera's
    ground homography (w = 1 / depth) and for published dataset matrices with H[2,2] > 0. If the
    matrix has the other sign, pass `front_px`, a pixel known to see the ground, and the sign is
    taken from it. Rows with w <= 1e-12 * (|h31 u| + |h32 v| + |h33|) (on or behind the horizon)
    are NaN, with `apply_with_mask` giving the mask. Raises GeometryError on a non-finite or
    singular matrix.
    """
    mat = _check_matrix(H, 3, "homography")
    if front_px is not None:
        ref = np.asarray(front_px, dtype=np.float64).reshape(-1)
        if ref.shape != (2,) or not np.isfinite(ref).all():
            raise InputError(f"homography front_px: expected one finite (u, v) pixel, got {front_px!r}")
        w = mat[2, :2] @ ref + mat[2, 2]
        scale = np.abs(mat[2, :2]) @ np.abs(ref) + abs(mat[2, 2])
        if abs(w) <= W_RELATIVE_TOL * scale:
            raise GeometryError(f"homography front_px {ref.tolist()} lies on the horizon (w = {w})")
        if w < 0:
            mat = -mat
    return _projective(mat, source, target, check=False)


def matrix4(M: object, *, source: str, target: str) -> Projective:
    """(N, 3) points in `source` -> (N, 3) in `target` by a 4x4 homogeneous matrix (rigid, affine
    or projective, with the same w > 0 rule as `homography`). GeometryError if singular."""
    return _projective(_check_matrix(M, 4, "4x4 matrix"), source, target, check=False)


def affine(A: object, b: object, *, source: str, target: str) -> Projective:
    """x' = A x + b on (N, k) points (k = 2 or 3). GeometryError if A is singular."""
    a = np.asarray(A, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] not in (2, 3):
        raise GeometryError(f"affine: A must be 2x2 or 3x3, got shape {a.shape}")
    k = a.shape[0]
    mat = np.eye(k + 1)
    mat[:k, :k] = a
    mat[:k, k] = np.asarray(b, dtype=np.float64).reshape(k)
    return _projective(_check_matrix(mat, k + 1, "affine matrix"), source, target, check=False)


def scale_offset_2d(
    scale: tuple[float, float] | float, offset: tuple[float, float] = (0.0, 0.0), *, source: str, target: str
) -> Projective:
    """(u, v) -> (sx u + ox, sy v + oy): metres per pixel plus an offset, or any axis rescaling."""
    sx, sy = (scale, scale) if np.isscalar(scale) else scale  # type: ignore[misc]
    return affine(np.diag([sx, sy]), offset, source=source, target=target)


def crop_pyramid_to_image(
    crop_origin_px: tuple[float, float] = (0.0, 0.0), level: int = 0, *, source: str = "crop", target: str = "image"
) -> Projective:
    """Pixels of a crop of pyramid level `level` -> pixels of the full-resolution image.

    Pixel centres are integers (OpenCV convention); each level halves the size, so a level-L pixel
    centre u is at full-resolution (u + 0.5) * 2**L - 0.5; `crop_origin_px` is the crop's top-left
    pixel centre in level-L pixels.
    """
    if int(level) != level or level < 0:
        raise InputError(f"crop_pyramid_to_image: level must be a non-negative integer, got {level!r}")
    f = float(2 ** int(level))
    x0, y0 = crop_origin_px
    return affine(np.diag([f, f]), [(x0 + 0.5) * f - 0.5, (y0 + 0.5) * f - 0.5], source=source, target=target)


def swap_xy(*, source: str, target: str) -> Projective:
    """(a, b) -> (b, a): e.g. (row, col) pixels, as in the ETH homographies, to (x=col, y=row)."""
    return affine([[0.0, 1.0], [1.0, 0.0]], [0.0, 0.0], source=source, target=target)
