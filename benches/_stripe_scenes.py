"""Laser-stripe frames for the stripe detector's robustness benchmark, with exact truth.

Written for the benchmark alone: it shares no code, geometry or seeds with
``rangefuse.simulate.stripe`` (on which the detector was developed). A 1280 x 720 camera
tilted 12 degrees from looking straight down, 0.42 m above a floor; a laser sheet from 0.12 m
up the image's y, rolled 2.5 degrees about the optical axis (the stripe is never parallel to
the rows); a relief of a 30 mm box with vertical walls and a 20 mm ramp, moved by a stage.

**Truth.** For column u the laser plane and the plane of the column's rays meet in a line;
the stripe is where that line meets the relief (a sign change of height above the floor minus
the relief, bisected to 1e-7 px), kept only if the camera sees the point and the laser reaches
it (both segments marched over the height field). Truth is computed at four sub-columns per
column, so a column whose stripe is steep holds a range of rows: the error of a reported row is
its distance to that range.

**Image.** The line's profile across rows is a Gaussian of FWHM ``w(u)`` (changing linearly
across the image) integrated over each pixel by 16 sub-rows x 4 sub-columns; times the peak
brightness, the surface's albedo and the laser speckle; on the ambient light (level, gradient,
floor texture, blobs, specular patches); then shot noise (Gaussian, variance ``gain * mean``),
read noise and 8-bit rounding with clipping at 255.

**Speckle** multiplies the laser light: ``S = exp(a z - a^2 / 2)`` with ``z`` white noise
smoothed by a Gaussian of ``grain_px`` and scaled to unit variance, ``a^2 = ln(1 + C^2)``, so
that ``E S = 1`` and the contrast ``std S = C``.

**The Cramer-Rao bound** of the centre c in one column (:func:`crb_centre_px`). The pixel values
y near the line are, to second order, Gaussian with mean ``mu(theta)`` and covariance
``Sigma(theta)``, theta = (c, peak, width, ambient):

- ``mu_i = b_i + L_i``, ``L_i = P a g_i(c, w)`` the laser light in pixel i (g the
  pixel-integrated profile), ``b_i`` the ambient;
- ``Sigma = diag(read^2 + gain mu_i + 1/12) + C^2 diag(L) R diag(L)``: read noise, shot noise,
  rounding, and speckle, correlated between rows as the smoothed field is:
  ``R_ij = (exp(a^2 rho(i - j)) - 1) / (exp(a^2) - 1)``, ``rho`` the smoothing kernel's
  normalised autocorrelation.

For a Gaussian model the Fisher information is (Kay, Fundamentals of Statistical Signal
Processing I, eq. 3.31) ``J_kl = d_k mu^T Sigma^-1 d_l mu + 1/2 tr(Sigma^-1 d_k Sigma Sigma^-1
d_l Sigma)``; the bound on any unbiased centre is ``var(c_hat) >= [J^-1]_cc``, the nuisance
parameters unknown. Clipped pixels carry (almost) no information about c and are left out.
The derivatives are taken by central differences of the model itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

W, H = 1280, 720
FX = FY = 1050.0
CX, CY = 642.6, 357.1
SUB_ROWS, SUB_COLS = 16, 4
READ_NOISE = 1.2
GAIN = 0.25  # grey levels per electron: shot-noise variance = GAIN * mean


def _rot(axis, deg: float) -> np.ndarray:
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    t = math.radians(deg)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(t) * kx + (1 - math.cos(t)) * kx @ kx


# --- the rig --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Rig:
    """Camera pose over the floor and the laser plane (camera frame, metres)."""

    height_m: float = 0.42
    tilt_deg: float = 12.0
    laser_origin: tuple = (0.0, -0.12, 0.01)
    laser_roll_deg: float = 2.5
    crossing_m: float = 0.44

    @property
    def r_world_camera(self) -> np.ndarray:
        # Looking down (camera z = -world z, camera y = -world y), tilted about camera x.
        down = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
        return down @ _rot((1, 0, 0), self.tilt_deg)

    @property
    def camera_position(self) -> np.ndarray:
        return np.array([0.0, 0.0, self.height_m])

    @property
    def plane(self) -> tuple[np.ndarray, float]:
        """``(n, d)``: camera-frame points with ``n . X = d``, ``|n| = 1``, ``d > 0``."""
        d_line = _rot((0, 0, 1), self.laser_roll_deg) @ np.array([1.0, 0, 0])
        o = np.asarray(self.laser_origin)
        p = np.array([0.0, 0.0, self.crossing_m])
        n = np.cross(d_line, p - o)
        n /= np.linalg.norm(n)
        d = float(n @ o)
        return (n, d) if d > 0 else (-n, -d)

    def to_world(self, x_cam: np.ndarray) -> np.ndarray:
        return x_cam @ self.r_world_camera.T + self.camera_position

    def ray(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.stack([(u - CX) / FX, (v - CY) / FY, np.ones_like(u)], -1)

    def on_plane(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        n, d = self.plane
        r = self.ray(u, v)
        return r * (d / (r @ n))[..., None]


# --- the relief -----------------------------------------------------------------------------------
def relief(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Heights above the floor (m) at world (x, y): a 30 mm box with vertical walls, a ramp
    rising 20 mm over 100 mm and ending in a wall, a floor waviness of 1 mm."""
    box = np.where((x > -0.13) & (x < -0.05) & (y > -0.03) & (y < 0.025), 0.030, 0.0)
    ramp_in = (x > 0.03) & (x < 0.15) & (y > -0.06) & (y < 0.04)
    ramp = np.where(ramp_in, 0.020 * (y + 0.06) / 0.10, 0.0)
    wave = 0.001 * np.sin(x / 0.021) * np.cos(y / 0.033)
    return np.maximum(box, ramp) + wave


def floor_albedo(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return 0.8 + 0.15 * np.sin(x / 0.013 + 1.0) * np.sin(y / 0.017) + 0.05 * np.cos(x / 0.004)


def _visible(rig: Rig, pw: np.ndarray, src_w: np.ndarray, stage: float) -> np.ndarray:
    """Whether the segments from ``src_w`` (3,) to the world points pw (N, 3) clear the relief."""
    t = np.linspace(0.0, 1.0, 120)[:-2]  # stop short of the point itself
    seg = src_w[None, None, :] + t[None, :, None] * (pw[:, None, :] - src_w[None, None, :])
    h = relief(seg[..., 0], seg[..., 1] + stage)
    return ~np.any(seg[..., 2] < h - 2e-4, axis=1)


def stripe_truth(rig: Rig, u: np.ndarray, stage: float) -> tuple[np.ndarray, np.ndarray]:
    """``(v, points_cam)`` per column position u (N,): the stripe's row (NaN: none, or not
    seen, or not lit, or two visible stripes) and its camera-frame point."""
    vs = np.arange(-40.0, H + 40.0, 2.0)
    uu, vv = np.meshgrid(u, vs)

    def g(uq, vq):
        n, d = rig.plane
        r = rig.ray(uq, vq)
        nr = r @ n
        t = np.where(nr > 1e-9, d / np.where(nr > 1e-9, nr, 1.0), np.nan)
        xw = rig.to_world(r * t[..., None])
        out = xw[..., 2] - relief(xw[..., 0], xw[..., 1] + stage)
        return np.where(np.isfinite(out), out, 1.0)  # no intersection in front: "above"

    gv = g(uu, vv)
    kk, cols = np.nonzero(np.signbit(gv[1:]) != np.signbit(gv[:-1]))
    lo, hi = vs[kk].copy(), vs[kk + 1].copy()
    uc = u[cols]
    glo = g(uc, lo)
    for _ in range(32):
        mid = 0.5 * (lo + hi)
        gm = g(uc, mid)
        same = np.signbit(gm) == np.signbit(glo)
        lo, glo, hi = np.where(same, mid, lo), np.where(same, gm, glo), np.where(same, hi, mid)
    v0 = 0.5 * (lo + hi)
    pc = rig.on_plane(uc, v0)
    pw = rig.to_world(pc)
    laser_w = rig.to_world(np.asarray(rig.laser_origin)[None])[0]
    ok = _visible(rig, pw, rig.camera_position, stage) & _visible(rig, pw, laser_w, stage)
    ok &= (v0 >= -0.5) & (v0 <= H - 0.5)
    n_ok = np.bincount(cols[ok], minlength=u.size)
    v_out = np.full(u.size, np.nan)
    p_out = np.full((u.size, 3), np.nan)
    one = ok & (n_ok[cols] == 1)
    v_out[cols[one]] = v0[one]
    p_out[cols[one]] = pc[one]
    return v_out, p_out


# --- cases ----------------------------------------------------------------------------------------
@dataclass
class Case:
    """One frame's recipe. Widths are FWHM in px; brightness in grey levels for albedo 1."""

    seed: int
    group: str
    speckle: float = 0.10
    grain_px: float = 0.7
    width_left: float = 2.0
    width_right: float = 2.0
    peak: float = 160.0
    ambient: float = 15.0
    gradient: float = 0.0  # grey levels from the top row to the bottom
    stage_m: float = 0.0
    speculars: list = field(default_factory=list)  # (u0, v0, w, h, level)
    blobs: list = field(default_factory=list)  # (u0, v0, sigma, level)
    second: Optional[tuple] = None  # (u_start, u_end, dv, ratio)
    occluders: list = field(default_factory=list)  # (u_start, u_end)
    blur_px: int = 0
    interlace_shift_m: float = 0.0
    bayer: bool = False


@dataclass
class Frame:
    image: np.ndarray  # (H, W) uint8, or a raw Bayer mosaic (RGGB)
    v_lo: np.ndarray  # (W,) truth interval per column (NaN: no stripe)
    v_hi: np.ndarray
    v_mid: np.ndarray
    points: np.ndarray  # (W, 3) camera-frame truth at the column centre
    crb_px: np.ndarray  # (W,) the Cramer-Rao bound's standard deviation (NaN where none)
    case: Case
    partial: np.ndarray  # (W,) bool: the line covers only part of the column


def _speckle(rng, shape, contrast: float, grain: float) -> np.ndarray:
    import cv2

    if contrast <= 0:
        return np.ones(shape)
    z = rng.standard_normal(shape)
    k = _kernel(grain)
    z = cv2.sepFilter2D(z, cv2.CV_64F, k, k, borderType=cv2.BORDER_REFLECT)
    z /= math.sqrt(np.sum(k**2) ** 2)
    a = math.sqrt(math.log1p(contrast**2))
    return np.exp(a * z - 0.5 * a * a)


def _kernel(grain: float) -> np.ndarray:
    r = max(1, int(math.ceil(4 * grain)))
    x = np.arange(-r, r + 1, dtype=float)
    k = np.exp(-0.5 * (x / grain) ** 2)
    return k / k.sum()


def _line_profile(v_sub: np.ndarray, width: np.ndarray) -> np.ndarray:
    """The laser light per pixel (H, W), unit peak, from sub-column truth (W*SUB_COLS,)."""
    sub = (np.arange(SUB_ROWS) + 0.5) / SUB_ROWS - 0.5
    out = np.zeros((H + 2, W))  # two spare rows catch the band's clipped ends
    sig = width / 2.3548
    k = int(math.ceil(4.0 * sig.max())) + 2
    cols = np.arange(W)
    for j in range(SUB_COLS):
        vj = v_sub[j::SUB_COLS]
        ok = np.isfinite(vj)
        if not ok.any():
            continue
        c = np.where(ok, vj, -1e6)
        rows = np.rint(np.where(ok, vj, 0)).astype(int)[None, :] + np.arange(-k, k + 1)[:, None]
        acc = np.zeros(rows.shape)
        for s in sub:
            acc += np.exp(-0.5 * ((rows + s - c[None, :]) / sig[None, :]) ** 2)
        acc = np.where(ok[None, :], acc / SUB_ROWS, 0.0)
        inside = (rows >= 0) & (rows < H)
        tgt = np.where(inside, rows, H)
        np.add.at(out, (tgt, np.broadcast_to(cols, rows.shape)), acc)
    return out[:H] / SUB_COLS


def _ambient(case: Case, rig: Rig) -> np.ndarray:
    vv, uu = np.mgrid[0:H, 0:W].astype(float)
    amb = case.ambient * (1 + 0.2 * np.sin(uu / 97.0) * np.cos(vv / 61.0))
    amb += case.gradient * vv / H + 0.3 * case.gradient * uu / W
    for u0, v0, s, lev in case.blobs:
        amb += lev * np.exp(-0.5 * ((uu - u0) ** 2 + (vv - v0) ** 2) / s**2)
    for u0, v0, w, h, lev in case.speculars:
        # A soft-edged rectangle (a highlight off a shiny part), 2 px edges.
        fu = 0.5 * (np.tanh((uu - u0 + w / 2) / 2) - np.tanh((uu - u0 - w / 2) / 2))
        fv = 0.5 * (np.tanh((vv - v0 + h / 2) / 2) - np.tanh((vv - v0 - h / 2) / 2))
        amb += lev * fu * fv
    return amb


def render(case: Case, rig: Rig = Rig()) -> Frame:
    rng = np.random.default_rng([case.seed, 0x5BE])
    us = np.arange(W * SUB_COLS) / SUB_COLS - 0.5 + 0.5 / SUB_COLS
    v_sub, p_sub = stripe_truth(rig, us, case.stage_m)
    width = np.linspace(case.width_left, case.width_right, W)
    prof = _line_profile(v_sub, width)
    vc, pc = stripe_truth(rig, np.arange(W, dtype=float), case.stage_m)
    pw = rig.to_world(np.nan_to_num(pc))
    alb = floor_albedo(pw[:, 0], pw[:, 1] + case.stage_m)
    lit = np.ones(W)
    for a, b in case.occluders:
        lit[a:b] = 0.0
    laser = case.peak * prof * (alb * lit)[None, :]
    if case.second is not None:
        a, b, dv, ratio = case.second
        v2 = v_sub.copy()
        uu = us
        inside = (uu >= a) & (uu < b)
        v2 = np.where(inside, v_sub + dv + 8e-5 * (uu - a) * (uu - b), np.nan)
        laser += ratio * case.peak * _line_profile(v2, width) * alb[None, :]
    laser *= _speckle(rng, (H, W), case.speckle, case.grain_px)
    amb = _ambient(case, rig)
    for a, b in case.occluders:
        amb[:, a:b] = 4.0
    mean = amb + laser
    if case.blur_px > 1:
        import cv2

        mean = cv2.blur(mean, (1, case.blur_px), borderType=cv2.BORDER_REFLECT)
    if case.interlace_shift_m:
        other = render(_shifted(case), rig)
        mean_o = other.image.astype(float)
    img = mean + rng.standard_normal(mean.shape) * np.sqrt(READ_NOISE**2 + GAIN * mean)
    out = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    if case.interlace_shift_m:
        out[1::2] = np.clip(np.rint(mean_o[1::2]), 0, 255).astype(np.uint8)
    vs = v_sub.reshape(W, SUB_COLS)
    lo, hi = np.nanmin(_nan_ok(vs), axis=1), np.nanmax(_nan_ok(vs), axis=1)
    # A column the line crosses only in part (it ends there, at a shadow or an occluder) holds
    # the rows of its lit part; it may be reported or not ("partial").
    some = np.any(np.isfinite(vs), axis=1) & (lit > 0)
    full = np.all(np.isfinite(vs), axis=1) & (lit > 0)
    lo, hi = np.where(some, lo, np.nan), np.where(some, hi, np.nan)
    mid = np.where(full, vc, np.nan)
    if case.bayer:
        out = _mosaic(case, mean, rng)
    crb = crb_centre_px(mid, width, case.peak * alb * lit, amb, case)
    return Frame(out, lo, hi, mid, pc, crb, case, some & ~full)


def _nan_ok(a: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(a), a, np.nan)


def _shifted(case: Case) -> Case:
    import dataclasses

    return dataclasses.replace(case, seed=case.seed + 7919, interlace_shift_m=0.0,
                               stage_m=case.stage_m + case.interlace_shift_m)  # fmt: skip


def _mosaic(case: Case, grey_mean: np.ndarray, rng) -> np.ndarray:
    """An RGGB raw frame: a red laser (crosstalk 0.12 into green, 0.03 into blue), white-ish
    ambient light; each pixel keeps its filter's channel, with its own noise."""
    amb = _ambient(case, Rig())
    laser = grey_mean - amb
    chan = np.zeros((H, W))
    r = np.zeros((H, W), bool)
    r[0::2, 0::2] = True
    b = np.zeros((H, W), bool)
    b[1::2, 1::2] = True
    g = ~(r | b)
    chan[r] = (amb + laser)[r]
    chan[g] = (0.9 * amb + 0.12 * laser)[g]
    chan[b] = (0.7 * amb + 0.03 * laser)[b]
    img = chan + rng.standard_normal(chan.shape) * np.sqrt(READ_NOISE**2 + GAIN * chan)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


# --- the bound ---------------------------------------------------------------------------------
def _speckle_corr(case: Case, n: int) -> np.ndarray:
    k = _kernel(case.grain_px)
    ac = np.correlate(k, k, mode="full")
    ac = ac / ac.max()
    mid = ac.size // 2
    lag = np.abs(np.arange(n)[:, None] - np.arange(n)[None, :])
    rho = np.where(lag <= mid, ac[np.minimum(mid + lag, ac.size - 1)], 0.0)
    a2 = math.log1p(case.speckle**2)
    return (np.exp(a2 * rho) - 1.0) / (np.exp(a2) - 1.0) if case.speckle > 0 else rho * 0


def crb_centre_px(
    centre: np.ndarray, width: np.ndarray, peak: np.ndarray, amb: np.ndarray, case: Case
) -> np.ndarray:
    """The bound's standard deviation (W,) px (module docstring) in every fourth column, NaN
    elsewhere and where there is no stripe."""
    half = 14
    n = 2 * half + 1
    out = np.full(W, np.nan)
    cols = np.flatnonzero(np.isfinite(centre) & (peak > 0))
    cols = cols[cols % 4 == 0]  # every fourth column: the bound varies slowly along the line
    if cols.size == 0:
        return out
    r0 = np.rint(centre[cols]).astype(int)
    rows = r0[:, None] + np.arange(-half, half + 1)[None, :]  # (M, n)
    inside = (rows >= 0) & (rows < H)
    b = amb[np.clip(rows, 0, H - 1), cols[:, None]]
    rcorr = _speckle_corr(case, n)
    sub = (np.arange(SUB_ROWS) + 0.5) / SUB_ROWS - 0.5

    def model(th):
        c, p, w, b0 = th
        s = w / 2.3548
        g = np.mean(np.exp(-0.5 * ((rows[..., None] + sub - c[:, None, None]) / s[:, None, None])
                           ** 2), axis=-1)  # fmt: skip
        lz = p[:, None] * g
        mu = b * b0[:, None] + lz
        cov = (READ_NOISE**2 + 1.0 / 12.0 + GAIN * mu)[..., None] * np.eye(n)
        cov = cov + case.speckle**2 * lz[:, :, None] * lz[:, None, :] * rcorr[None]
        return mu, cov

    th = [centre[cols], peak[cols], width[cols], np.ones(cols.size)]
    mu0, cov0 = model(th)
    use = inside & (mu0 < 254.5)  # clipped pixels carry no information on c
    steps = [1e-3, 1e-3 * np.maximum(peak[cols], 1), 1e-3 * width[cols], np.full(cols.size, 1e-3)]
    dmu, dcov = [], []
    for k in range(4):
        tp = [t.copy() for t in th]
        tm = [t.copy() for t in th]
        tp[k] = tp[k] + steps[k]
        tm[k] = tm[k] - steps[k]
        mp, cp = model(tp)
        mm, cm = model(tm)
        dmu.append((mp - mm) / (2 * steps[k] if np.ndim(steps[k]) == 0 else 2 * steps[k][:, None]))
        sk = steps[k] if np.ndim(steps[k]) == 0 else steps[k][:, None, None]
        dcov.append((cp - cm) / (2 * sk))
    mask = use[:, :, None] & use[:, None, :]
    eye = np.eye(n)[None]
    cov = np.where(mask, cov0, eye)
    inv = np.linalg.inv(cov)
    inv = np.where(mask, inv, 0.0)
    j = np.zeros((cols.size, 4, 4))
    for k in range(4):
        for m in range(k, 4):
            a = np.einsum("mi,mij,mj->m", dmu[k] * use, inv, dmu[m] * use)
            t1 = np.einsum("mij,mjk->mik", inv, np.where(mask, dcov[k], 0.0))
            t2 = np.einsum("mij,mjk->mik", inv, np.where(mask, dcov[m], 0.0))
            a = a + 0.5 * np.einsum("mij,mji->m", t1, t2)
            j[:, k, m] = j[:, m, k] = a
    with np.errstate(invalid="ignore"):
        var = np.linalg.pinv(j)[:, 0, 0]
    out[cols] = np.sqrt(np.where(var > 0, var, np.nan))
    return out


# --- checkerboard views under the line --------------------------------------------------------
PATTERN = (9, 6)
SQUARE_M = 0.025


def _board_albedo(bx: np.ndarray, by: np.ndarray) -> np.ndarray:
    """White 1, black 0.12 squares, a one-square white margin, NaN off the board."""
    cols, rows = PATTERN
    ix, iy = np.floor(bx / SQUARE_M) + 1, np.floor(by / SQUARE_M) + 1
    on = (bx >= -2 * SQUARE_M) & (bx <= (cols + 1) * SQUARE_M)
    on &= (by >= -2 * SQUARE_M) & (by <= (rows + 1) * SQUARE_M)
    sq = (ix >= 0) & (ix <= cols) & (iy >= 0) & (iy <= rows)
    black = sq & ((ix + iy) % 2 == 1)
    return np.where(on, np.where(black, 0.12, 1.0), np.nan)


def board_pose(rng, k: int) -> np.ndarray:
    """The k-th of the benchmark's board poses (t_camera_board, 4 x 4), jittered by ``rng``."""
    axes = [(1, 0, 0), (0, 1, 0), (1, 1, 0), (1, -1, 0), (1, 0, 0), (0, 1, 0)]
    degs = [22, -20, 16, -18, -15, 25]
    r = _rot(axes[k % 6], degs[k % 6] + rng.uniform(-3, 3)) @ _rot((0, 0, 1), rng.uniform(-8, 8))
    centre = np.array([rng.uniform(-0.02, 0.02), rng.uniform(-0.015, 0.015),
                       0.43 + rng.uniform(-0.03, 0.03)])  # fmt: skip
    mid = np.array([(PATTERN[0] - 1) / 2, (PATTERN[1] - 1) / 2, 0.0]) * SQUARE_M
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = centre - r @ mid
    return t


def render_board_view(rig: Rig, t_cb: np.ndarray, seed: int, *, speckle: float = 0.10,
                      width: float = 2.5, peak: float = 170.0) -> tuple:  # fmt: skip
    """``(laser_off, laser_on)`` uint8 images of the board at ``t_cb`` with the line on it."""
    rng = np.random.default_rng([seed, 0xB0A])
    r, t = t_cb[:3, :3], t_cb[:3, 3]
    n_b = r[:, 2]
    ss = 3
    o = (np.arange(ss) + 0.5) / ss - 0.5
    vv, uu = np.mgrid[0:H, 0:W].astype(float)
    acc = np.zeros((H, W))
    for du in o:
        for dv in o:
            ray = rig.ray(uu + du, vv + dv)
            lam = (n_b @ t) / (ray @ n_b)
            local = (ray * lam[..., None] - t) @ r
            a = _board_albedo(local[..., 0], local[..., 1])
            acc += np.where(np.isfinite(a), 200.0 * a, 45.0)
    board = acc / ss**2
    us = np.arange(W * SUB_COLS) / SUB_COLS - 0.5 + 0.5 / SUB_COLS
    vs = np.arange(-40.0, H + 40.0, 2.0)
    ug, vg = np.meshgrid(us, vs)

    def f(uq, vq):
        x = rig.on_plane(uq, vq)
        return (x - t) @ n_b

    fv = f(ug, vg)
    ch = np.signbit(fv[1:]) != np.signbit(fv[:-1])
    k = np.argmax(ch, axis=0)
    lo, hi = vs[k].copy(), vs[k + 1].copy()
    flo = f(us, lo)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        fm = f(us, mid)
        same = np.signbit(fm) == np.signbit(flo)
        lo, flo, hi = np.where(same, mid, lo), np.where(same, fm, flo), np.where(same, hi, mid)
    v_sub = np.where(ch.any(axis=0), 0.5 * (lo + hi), np.nan)
    pts = rig.on_plane(us, np.nan_to_num(v_sub))
    local = (pts - t) @ r
    alb = _board_albedo(local[:, 0], local[:, 1])
    v_sub = np.where(np.isfinite(alb), v_sub, np.nan)
    prof = _line_profile(v_sub, np.full(W, width))
    alb_c = np.nan_to_num(alb.reshape(W, SUB_COLS).mean(axis=1))
    laser = peak * prof * alb_c[None, :] * _speckle(rng, (H, W), speckle, 0.7)

    def shoot(mean):
        img = mean + rng.standard_normal(mean.shape) * np.sqrt(READ_NOISE**2 + GAIN * mean)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    return shoot(board), shoot(board + laser)
