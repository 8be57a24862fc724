"""Scan-to-map registration for ``--refine-poses``: a correlative matcher.

Each scan is matched against a map of hits before the mapper sees it. The map
holds kernel densities of the hits (:class:`HitMap`: a Gaussian per hit, centred
where it is), divided by their local maximum around the sensor; the scan's end
points are scored on it for every pose of a grid over x, y and yaw around the
predicted pose, coarse (a wide field, one-cell and half-degree steps, bilinear
lookups) then finer around the best (a narrow field, quarter- and sixteenth-cell
steps, looked up through its log biquadratically: :func:`_lookup_logquad`). The
search runs in a small numba kernel (:func:`search`), tested against a plain
numpy version.

The predicted pose is the input pose corrected by the last correction found
(``offset``), so that a drift or a localiser's jump that persists is followed
and the search window stays small.  A scan whose best pose scores no better than
the prediction, or matches too few of its points, keeps the prediction.

Poses of a localiser or an external trajectory jitter around the truth without
drifting. For them the map to match against is better made first, from every
scan of the log at its input pose (:meth:`PoseRefiner.add_reference`, then
:meth:`PoseRefiner.freeze`): the jitter averages out, so each wall's ridge lies
where the wall is, and each scan is then matched against that fixed map. A map
made of the scans refined so far instead follows the errors of the scans before
(on the simulated localiser noise of ``drive-noise-600s``: median error 3.4 cm
before, 2.1 cm after matching against the scans before, 0.7 cm after matching
against the map of every scan; docs/dependencies.md). Odometry drifts, and the
map of its poses is smeared, so odometry-only poses are matched against the scans
before them: that follows a drift, but closes no loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numba
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

Pose = tuple[float, float, float]


def _compose(a: Pose, b: Pose) -> Pose:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2])


def _inverse(a: Pose) -> Pose:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-(c * a[0] + s * a[1]), -(-s * a[0] + c * a[1]), -a[2])


@dataclass(frozen=True)
class RefineParams:
    """Parameters of the matcher (lengths in m, angles in rad)."""

    resolution: float = 0.05
    search_xy: float = 0.2
    search_yaw: float = math.radians(3.0)
    max_points: int = 180
    max_range: float = 20.0
    sigma_coarse: float = 2.0  # cells
    sigma_fine: float = 0.5  # cells
    count_floor: float = 2.0  # hits of a wall cell (per cell along it) that make a full ridge at least
    min_match: float = 0.1  # mean likelihood of the points at the best pose (fine field)
    min_points: int = 20
    min_gain: float = 0.05  # mean likelihood per point the best pose must gain over the prediction
    min_scans: int = 3  # scans in the map before the first one is matched
    field_every: int = 5  # scans between recomputed likelihood fields
    field_move: float = 0.5  # or when the sensor moved this far from where the field was made
    #: "input": the prior is centred on the pose from the log (a localiser's poses: unbiased, jittering);
    #: "previous": on the input corrected by the last correction (odometry: drifting)
    anchor: str = "input"
    prior_weight: float = 0.05  # per point, at one prior_xy / prior_yaw from the anchor
    prior_xy: float = 0.05
    prior_yaw: float = math.radians(0.5)


#: the parameters that change when scans are matched against the fixed map of the whole log
#: (:meth:`PoseRefiner.freeze`): a weak prior (it only holds the pose along a featureless corridor) and every
#: better pose taken (the map is not made of the matcher's own corrections, so there is no grain to follow)
FIXED_PRIOR_WEIGHT = 0.005
FIXED_MIN_GAIN = 0.0


@numba.njit(cache=True, nogil=True)
def _lookup(fld: NDArray[np.float32], gx: float, gy: float) -> float:
    """Bilinear value of a field at grid coordinates (cell centres at index + 0.5); 0 outside."""
    u = gx - 0.5
    v = gy - 0.5
    i0 = math.floor(u)
    j0 = math.floor(v)
    h, w = fld.shape
    if i0 < 0 or j0 < 0 or i0 + 1 >= w or j0 + 1 >= h:
        return 0.0
    fu = u - i0
    fv = v - j0
    a = fld[j0, i0] * (1.0 - fu) + fld[j0, i0 + 1] * fu
    b = fld[j0 + 1, i0] * (1.0 - fu) + fld[j0 + 1, i0 + 1] * fu
    return float(a * (1.0 - fv) + b * fv)


#: the log of a field value below which a point counts nothing (the log field's floor)
LOG_FLOOR = math.log(1e-9)


@numba.njit(cache=True, nogil=True)
def _lookup_logquad(logfld: NDArray[np.float32], gx: float, gy: float) -> float:
    """The field's value at grid coordinates from its log, interpolated biquadratically; 0 outside.

    ``logfld`` holds the log of the field at the cell centres (index + 0.5). The 3 x 3 centres around
    the point are interpolated with quadratic Lagrange weights, and the result exponentiated. A straight
    wall's density is a Gaussian of the distance to its line, whose log is a quadratic in x and y, so
    the interpolation peaks exactly where the wall is. A bilinear lookup of the field itself is
    piecewise linear, and its maximum lies at a cell centre: a matcher on it pulls every wall onto the
    centres of the cells (up to half a cell; Catmull-Rom still 0.11 cell at sigma = 1 cell).
    """
    u = gx - 0.5
    v = gy - 0.5
    i = round(u)
    j = round(v)
    h, w = logfld.shape
    if i < 1 or j < 1 or i + 1 >= w or j + 1 >= h:
        return 0.0
    t = u - i
    wu0 = 0.5 * t * (t - 1.0)
    wu1 = 1.0 - t * t
    wu2 = 0.5 * t * (t + 1.0)
    t = v - j
    wv0 = 0.5 * t * (t - 1.0)
    wv1 = 1.0 - t * t
    wv2 = 0.5 * t * (t + 1.0)
    total = 0.0
    for dj, wv in ((-1, wv0), (0, wv1), (1, wv2)):
        r = j + dj
        total += wv * (logfld[r, i - 1] * wu0 + logfld[r, i] * wu1 + logfld[r, i + 1] * wu2)
    return math.exp(total) if total > LOG_FLOOR else 0.0  # above 1 between centres: the ridge peaks there


def _quad_weights(t: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    """The quadratic Lagrange weights of the centres at -1, 0, 1 (numpy; the reference of :func:`_lookup_logquad`)."""
    return 0.5 * t * (t - 1), 1 - t * t, 0.5 * t * (t + 1)


@numba.njit(cache=True, nogil=True)
def search(
    fld: NDArray[np.float32],
    ox: float,
    oy: float,
    res: float,
    px: NDArray[np.float64],
    py: NDArray[np.float64],
    pose_x: float,
    pose_y: float,
    pose_yaw: float,
    dxs: NDArray[np.float64],
    dys: NDArray[np.float64],
    dths: NDArray[np.float64],
    prior: NDArray[np.float64],
    logquad: bool = False,
) -> NDArray[np.float64]:
    """The best of the candidate poses ``pose + (dx, dy, dth)``, every combination of the three arrays.

    The score of a pose is the summed likelihood of its points less the prior's penalty
    ``w ((x - ax)^2 + (y - ay)^2) / st^2 + w (yaw - ayaw)^2 / sth^2``.

    Args:
        fld: float32 (H, W) likelihood field, row 0 = lowest y; cell (j, i) covers
            ``[ox + i res, ox + (i + 1) res) x [oy + j res, ...)``.
        ox: field origin x (m).
        oy: field origin y (m).
        res: field resolution (m).
        px: float64 (N,) end points in the sensor frame, x.
        py: float64 (N,) end points in the sensor frame, y.
        pose_x: the pose searched around.
        pose_y: the pose searched around.
        pose_yaw: the pose searched around.
        dxs: offsets in x (m) tried.
        dys: offsets in y (m) tried.
        dths: offsets in yaw (rad) tried.
        prior: float64 (6,): ax, ay, ayaw, w, st, sth (w = 0: no prior).
        logquad: ``fld`` is the log of the field, looked up by :func:`_lookup_logquad` instead of bilinearly.

    Returns:
        float64 (4,): best dx, dy, dth and the score there (first best on ties, in the
        order dth, dx, dy).
    """
    n = px.shape[0]
    best = np.array([0.0, 0.0, 0.0, -np.inf])
    rx = np.empty(n)
    ry = np.empty(n)
    inv = 1.0 / res
    ax, ay, ath, w, st, sth = prior[0], prior[1], prior[2], prior[3], prior[4], prior[5]
    for k in range(dths.shape[0]):
        th = pose_yaw + dths[k]
        c = math.cos(th)
        s = math.sin(th)
        pen_th = w * ((th - ath) / sth) ** 2
        for m in range(n):
            rx[m] = c * px[m] - s * py[m]
            ry[m] = s * px[m] + c * py[m]
        for i in range(dxs.shape[0]):
            bx = (pose_x + dxs[i] - ox) * inv
            for j in range(dys.shape[0]):
                by = (pose_y + dys[j] - oy) * inv
                ex = pose_x + dxs[i] - ax
                ey = pose_y + dys[j] - ay
                total = -pen_th - w * (ex * ex + ey * ey) / (st * st)
                if logquad:
                    for m in range(n):
                        total += _lookup_logquad(fld, bx + rx[m] * inv, by + ry[m] * inv)
                else:
                    for m in range(n):
                        total += _lookup(fld, bx + rx[m] * inv, by + ry[m] * inv)
                if total > best[3]:
                    best[0] = dxs[i]
                    best[1] = dys[j]
                    best[2] = dths[k]
                    best[3] = total
    return best


def search_reference(
    fld: NDArray[np.float32],
    ox: float,
    oy: float,
    res: float,
    px: NDArray[np.float64],
    py: NDArray[np.float64],
    pose: Pose,
    dxs: NDArray[np.float64],
    dys: NDArray[np.float64],
    dths: NDArray[np.float64],
    prior: NDArray[np.float64],
    logquad: bool = False,
) -> NDArray[np.float64]:
    """:func:`search` in plain numpy (the reference of its test)."""
    h, w = fld.shape
    ax, ay, ath, pw, st, sth = prior
    best = np.array([0.0, 0.0, 0.0, -np.inf])
    for dth in dths:
        c, s = math.cos(pose[2] + dth), math.sin(pose[2] + dth)
        for dx in dxs:
            for dy in dys:
                penalty = pw * ((pose[2] + dth - ath) / sth) ** 2
                penalty += pw * ((pose[0] + dx - ax) ** 2 + (pose[1] + dy - ay) ** 2) / st**2
                u = (pose[0] + dx - ox + c * px - s * py) / res - 0.5
                v = (pose[1] + dy - oy + s * px + c * py) / res - 0.5
                i0, j0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
                if logquad:
                    ic, jc = np.round(u).astype(np.int64), np.round(v).astype(np.int64)
                    ok = (ic >= 1) & (jc >= 1) & (ic + 1 < w) & (jc + 1 < h)
                    ic, jc, tu, tv = ic[ok], jc[ok], (u - np.round(u))[ok], (v - np.round(v))[ok]
                    wu, wv = _quad_weights(tu), _quad_weights(tv)
                    lg = sum(
                        wv[a] * wu[b] * fld[jc + a - 1, ic + b - 1].astype(np.float64)
                        for a in range(3)
                        for b in range(3)
                    )
                    total = float(np.where(lg > LOG_FLOOR, np.exp(np.minimum(lg, 30.0)), 0.0).sum()) - penalty
                    if total > best[3]:
                        best[:] = (dx, dy, dth, total)
                    continue
                ok = (i0 >= 0) & (j0 >= 0) & (i0 + 1 < w) & (j0 + 1 < h)
                i0, j0, fu, fv = i0[ok], j0[ok], (u - np.floor(u))[ok], (v - np.floor(v))[ok]
                a = fld[j0, i0] * (1 - fu) + fld[j0, i0 + 1] * fu
                b = fld[j0 + 1, i0] * (1 - fu) + fld[j0 + 1, i0 + 1] * fu
                total = float((a * (1 - fv) + b * fv).sum()) - penalty
                if total > best[3]:
                    best[:] = (dx, dy, dth, total)
    return best


@numba.njit(cache=True, nogil=True)
def _splat(
    dens: NDArray[np.float32],
    x0: float,
    y0: float,
    res: float,
    wx: NDArray[np.float64],
    wy: NDArray[np.float64],
    sigma: float,
    reach: int,
) -> None:
    """Add a 2D Gaussian of ``sigma`` cells (unit integral) at each world point to ``dens``.

    The Gaussian covers the square of ``reach`` cells around the point's nearest cell centre.
    """
    h, w = dens.shape
    r = reach
    norm = 1.0 / (2.0 * math.pi * sigma * sigma)
    inv2 = 1.0 / (2.0 * sigma * sigma)
    for k in range(wx.shape[0]):
        u = (wx[k] - x0) / res - 0.5  # cell centres at integers
        v = (wy[k] - y0) / res - 0.5
        ic = round(u)
        jc = round(v)
        for j in range(max(jc - r, 0), min(jc + r + 1, h)):
            dy = j - v
            for i in range(max(ic - r, 0), min(ic + r + 1, w)):
                dx = i - u
                dens[j, i] += norm * math.exp(-(dx * dx + dy * dy) * inv2)


class HitMap:
    """Kernel densities of the hits on a grid that grows to hold what is added (float32, row 0 = lowest y).

    Each hit adds a Gaussian of each of ``sigmas`` (cells) centred where the hit is, so each layer
    samples at the cell centres a smooth density that peaks where the walls are. Counting hits per
    cell (or sharing each among its four nearest cells) and smoothing the counts would not: the
    smoothed counts of a wall off the cell centres peak nearer the centre that got the larger share.
    """

    def __init__(self, resolution: float, sigmas: tuple[float, ...] = (2.0, 0.5)) -> None:
        self.res = resolution
        self.sigmas = sigmas
        self.x0 = 0.0
        self.y0 = 0.0
        self.layers = [np.zeros((0, 0), np.float32) for _ in sigmas]

    def _fit(self, xmin: float, ymin: float, xmax: float, ymax: float) -> None:
        h, w = self.layers[0].shape
        inside = xmin >= self.x0 and ymin >= self.y0 and xmax < self.x0 + w * self.res
        if w and inside and ymax < self.y0 + h * self.res:
            return
        pad = 64 * self.res
        if w:
            xmin, ymin = min(xmin, self.x0), min(ymin, self.y0)
            xmax, ymax = max(xmax, self.x0 + w * self.res), max(ymax, self.y0 + h * self.res)
        nx0 = math.floor((xmin - pad) / self.res) * self.res
        ny0 = math.floor((ymin - pad) / self.res) * self.res
        nw = math.ceil((xmax + pad - nx0) / self.res)
        nh = math.ceil((ymax + pad - ny0) / self.res)
        di = round((self.x0 - nx0) / self.res)
        dj = round((self.y0 - ny0) / self.res)
        for k, old in enumerate(self.layers):
            grown = np.zeros((nh, nw), np.float32)
            if w:
                grown[dj : dj + h, di : di + w] = old
            self.layers[k] = grown
        self.x0, self.y0 = nx0, ny0

    def add(self, wx: NDArray[np.float64], wy: NDArray[np.float64]) -> None:
        """Add one hit at each world point."""
        if wx.size == 0:
            return
        self._fit(float(wx.min()), float(wy.min()), float(wx.max()), float(wy.max()))
        wx, wy = np.ascontiguousarray(wx, np.float64), np.ascontiguousarray(wy, np.float64)
        for k, (layer, sigma) in enumerate(zip(self.layers, self.sigmas, strict=True)):
            # the last (fine) layer is read through its log (_lookup_logquad): its tails must hold for two
            # cells more than the 3 sigma a bilinear lookup needs
            reach = math.ceil(3.0 * sigma) + (2 if k == len(self.layers) - 1 else 0)
            _splat(layer, self.x0, self.y0, self.res, wx, wy, sigma, reach)

    def window(self, cx: float, cy: float, half: float) -> tuple[list[NDArray[np.float32]], float, float]:
        """Each layer's densities in the square of half-size ``half`` around (cx, cy), and its origin."""
        h, w = self.layers[0].shape
        i0 = max(0, math.floor((cx - half - self.x0) / self.res))
        j0 = max(0, math.floor((cy - half - self.y0) / self.res))
        i1 = min(w, math.ceil((cx + half - self.x0) / self.res))
        j1 = min(h, math.ceil((cy + half - self.y0) / self.res))
        if i1 <= i0 or j1 <= j0:
            return [np.zeros((0, 0), np.float32) for _ in self.layers], cx, cy
        return [layer[j0:j1, i0:i1] for layer in self.layers], self.x0 + i0 * self.res, self.y0 + j0 * self.res


@dataclass
class _Field:
    coarse: NDArray[np.float32]
    fine_log: NDArray[np.float32]  # the log of the fine field (LOG_FLOOR where it is below e^LOG_FLOOR)
    ox: float
    oy: float
    cx: float
    cy: float
    made_at: int
    reach: float = 0.0


@dataclass
class Corrections:
    """Every correction applied (refined pose against the input pose), for the report."""

    translation: list[float] = field(default_factory=list)
    rotation: list[float] = field(default_factory=list)
    kept: dict[str, int] = field(default_factory=dict)

    def summary(self) -> dict[str, object]:
        """Median, p95 and max of the translation (m) and rotation (deg) corrections, and the scans kept."""
        out: dict[str, object] = {"scans_refined": len(self.translation), "scans_kept": dict(self.kept)}
        for name, values, scale in (("translation_m", self.translation, 1.0), ("rotation_deg", self.rotation, 1.0)):
            if values:
                a = np.abs(np.asarray(values)) * scale
                out[name] = {
                    "median": round(float(np.median(a)), 6),
                    "p95": round(float(np.percentile(a, 95)), 6),
                    "max": round(float(a.max()), 6),
                }
            else:
                out[name] = None
        return out


class PoseRefiner:
    """Refines scan poses one after the other against the hits of the scans before (see the module)."""

    def __init__(self, params: RefineParams | None = None) -> None:
        self.p = params or RefineParams()
        self.hits = HitMap(self.p.resolution, (self.p.sigma_coarse, self.p.sigma_fine))
        self.offset: Pose = (0.0, 0.0, 0.0)
        self.scans = 0
        self.corrections = Corrections()
        self._field: _Field | None = None
        #: whether the map is the fixed map of the whole log (:meth:`freeze`), no longer grown by refined scans
        self.fixed = False
        #: scans whose hits made the fixed map
        self.reference_scans = 0

    def add_reference(
        self, pose: Pose, local_angles: NDArray[np.float64], ranges: NDArray[np.floating], rmin: float, rmax: float
    ) -> None:
        """Add a scan's hits at its input pose to the map (the first pass over a log, before :meth:`freeze`)."""
        px, py = self._points(local_angles, ranges, rmin, rmax)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        self.hits.add(pose[0] + c * px - s * py, pose[1] + s * px + c * py)
        self.reference_scans += 1

    def freeze(self) -> None:
        """Match the scans from now on against the map made so far, which no longer grows."""
        self.fixed = True
        self.p = replace(self.p, prior_weight=FIXED_PRIOR_WEIGHT, min_gain=FIXED_MIN_GAIN)
        self._field = None

    def _points(
        self, local_angles: NDArray[np.float64], ranges: NDArray[np.floating], rmin: float, rmax: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        r = np.asarray(ranges, np.float64)
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(r) & (r >= rmin) & (r < rmax) & (r <= self.p.max_range) & (r > 0)
        a, r = local_angles[ok], r[ok]
        return r * np.cos(a), r * np.sin(a)

    def _make_field(self, cx: float, cy: float, reach: float) -> _Field | None:
        half = reach + self.p.field_move + self.p.search_xy + 4 * self.p.sigma_coarse * self.p.resolution
        layers, ox, oy = self.hits.window(cx, cy, half)
        if not layers[0].any():
            return None
        fields = []
        for sigma, g in zip(self.hits.sigmas, layers, strict=True):
            # hit densities divided by their local maximum: every wall's ridge is 1 whatever its hit count
            top = ndimage.maximum_filter(g, size=2 * math.ceil(3 * sigma) + 1, mode="constant")
            floor = np.float32(self.p.count_floor / (math.sqrt(2 * math.pi) * sigma))
            fields.append((g / np.maximum(top, floor)).astype(np.float32))
        coarse, fine = fields
        fine_log = np.log(np.maximum(fine, np.float32(math.exp(LOG_FLOOR)))).astype(np.float32)
        return _Field(coarse, fine_log, ox, oy, cx, cy, self.scans, reach)

    def _field_at(self, cx: float, cy: float, reach: float) -> _Field | None:
        f = self._field
        stale = (
            f is None
            or (not self.fixed and self.scans - f.made_at >= self.p.field_every)
            or math.hypot(cx - f.cx, cy - f.cy) > self.p.field_move
            or reach > f.reach
        )
        if stale:
            self._field = self._make_field(cx, cy, reach)
        return self._field

    def refine(
        self, pose: Pose, local_angles: NDArray[np.float64], ranges: NDArray[np.floating], rmin: float, rmax: float
    ) -> Pose:
        """The refined pose of a scan, whose hits then join the map.

        Args:
            pose: the sensor pose in the map frame from the log (x, y, yaw).
            local_angles: float64 (N,) beam angles in the sensor frame.
            ranges: (N,) ranges (m), REP 117 values included.
            rmin: range_min.
            rmax: range_max.
        """
        px, py = self._points(local_angles, ranges, rmin, rmax)
        predicted = _compose(self.offset, pose)
        refined = predicted
        why = None
        if not self.fixed and self.scans < self.p.min_scans:
            why = "first scans of the map"
        elif px.size < self.p.min_points:
            why = f"fewer than {self.p.min_points} hits"
        else:
            reach = float(np.sqrt(px * px + py * py).max())
            fld = self._field_at(predicted[0], predicted[1], math.ceil(reach))
            if fld is None:
                why = "no map around the scan"
            else:
                anchor = pose if self.p.anchor == "input" else predicted
                refined, why = self._match(fld, predicted, anchor, px, py)
        if why is not None:
            self.corrections.kept[why] = self.corrections.kept.get(why, 0) + 1
        else:
            self.offset = _compose(refined, _inverse(pose))
            self.corrections.translation.append(math.hypot(refined[0] - pose[0], refined[1] - pose[1]))
            dyaw = math.atan2(math.sin(refined[2] - pose[2]), math.cos(refined[2] - pose[2]))
            self.corrections.rotation.append(math.degrees(dyaw))
        if not self.fixed:
            c, s = math.cos(refined[2]), math.sin(refined[2])
            self.hits.add(refined[0] + c * px - s * py, refined[1] + s * px + c * py)
        self.scans += 1
        return refined

    def _match(
        self, fld: _Field, predicted: Pose, anchor: Pose, px: NDArray[np.float64], py: NDArray[np.float64]
    ) -> tuple[Pose, str | None]:
        p = self.p
        step = max(1, math.ceil(px.size / p.max_points))
        sx, sy = np.ascontiguousarray(px[::step]), np.ascontiguousarray(py[::step])
        n = sx.size
        res = p.resolution
        ax, ay, ath = anchor[0], anchor[1], predicted[2] + math.remainder(anchor[2] - predicted[2], math.tau)
        prior = np.array([ax, ay, ath, p.prior_weight * n, p.prior_xy, p.prior_yaw])
        zero = np.zeros(1)
        o = (fld.ox, fld.oy, res, sx, sy, *predicted)
        base = search(fld.fine_log, *o, zero, zero, zero, prior, True)[3]
        xy = np.arange(-p.search_xy, p.search_xy + 1e-9, res)
        yaw_step = math.radians(0.5)
        ths = np.arange(-p.search_yaw, p.search_yaw + 1e-9, yaw_step)
        b = search(fld.coarse, *o, xy, xy, ths, prior)
        dx, dy, dth = b[0], b[1], b[2]
        for div in (4, 16):  # finer steps around the best, on the narrow field
            fine_xy = np.arange(-4, 5) * (res / div)
            fine_th = np.arange(-5, 6) * (yaw_step * 4 / (5 * div))
            b = search(fld.fine_log, *o, dx + fine_xy, dy + fine_xy, dth + fine_th, prior, True)
            dx, dy, dth = b[0], b[1], b[2]
        score = b[3]
        if score / n < p.min_match:
            return predicted, "too few points match the map"
        if score <= base + p.min_gain * n:
            return predicted, None  # no better than the prediction by more than sub-cell noise
        return (predicted[0] + dx, predicted[1] + dy, predicted[2] + dth), None


__all__ = ["Corrections", "HitMap", "PoseRefiner", "RefineParams", "search", "search_reference"]
