"""Where the base really is: the scanner's pose in the site frame from 2-D laser scans and the site map.

Pure core (numpy only). `localise` takes one or more scans from a standing base, the site map
(shared/site.py) and the odometry's prior pose with its covariance, and returns the scanner's pose
(x, y, θ), its covariance and a verdict:

  * matching: Gauss-Newton iterated from the prior under an outlier gate that shrinks from 12 cm to
    4 sigma. While the gate is coarse, each return is tied to its nearest feature facing the scanner
    (ICP's association, Huber loss), which pulls in features a cast beam would miss from a pose
    degrees off; at the fine gates each beam is cast in the map and the residual is measured minus
    predicted range, with the LDS-01's noise along the beam (Huber, then least squares). Beams at
    grazing incidence, beams passing a corner (they may hit either side of it) and beams whose
    target is near the range limits are left out of the fine fit;
  * covariance: the inverse Gauss-Newton information of the returns, scaled by the residual variance
    per degree of freedom, combined with the prior's information;
  * verdict: `good` when the 1-sigma position (worst direction) and heading uncertainties are under
    `Thresholds` (derived from the bricklaying tolerance, `Thresholds.from_tolerance`); otherwise the
    first of: too few returns, lost (too few returns on the map, or residuals too large), too few on features,
    geometry degenerate (the direction the scan leaves free, from the information's weakest
    eigenvector), too far from the prior, or uncertain (good geometry, too few scans: re-measure).

The ground truth never enters: only scans, the map and odometry. The scans must come from one pose
(the base standing still); the real LDS-01 sweeps for 0.2 s per scan, which only matters when moving.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from shared.site import LDS01, Lds01, Scan, SiteMap

GOOD, LOST, TOO_FEW, DEGENERATE, FAR, UNCERTAIN = "good", "lost", "too_few_points", "degenerate", "far_from_prior", \
    "uncertain"
CHI2_3DOF_999 = 16.266          # 99.9 % quantile of chi-square with 3 degrees of freedom
CHI2_2DOF_95 = 5.991            # 95 % quantile with 2 degrees of freedom: the 2-D 95 % ellipse


class LocaliseError(ValueError):
    """Bad input to the localiser (the message names the argument and what was expected)."""


@dataclass(frozen=True)
class Thresholds:
    """The largest 1-sigma uncertainties the bricklaying tolerance allows (`from_tolerance`)."""

    sigma_position_m: float     # along the worst direction
    sigma_heading_rad: float

    @classmethod
    def from_tolerance(cls, tolerance_m: float = 0.002, tolerance_yaw_rad: float = math.radians(1.0),
                       arm_error_m: float = 0.0004, arm_yaw_error_rad: float = math.radians(0.31),
                       lever_m: float = 0.42) -> Thresholds:
        """A brick is placed at lever ≤ `lever_m` (the arm's reach) from the base, so a base error (δp, δθ)
        moves it by |δp| + lever·|δθ|. What the arm leaves of the tolerance (its own placement error,
        README's wall run) is split evenly between the two terms, each at its 95 % bound: position
        with the 2-D 95 % radius (2.45 sigma), heading at 2 sigma; the brick's yaw takes δθ directly."""
        budget_m = tolerance_m - arm_error_m
        if budget_m <= 0:
            raise LocaliseError(f"the arm's own error {arm_error_m * 1e3:.2f} mm leaves nothing of the "
                                f"{tolerance_m * 1e3:.2f} mm tolerance for the base")
        sigma_p = budget_m / 2 / math.sqrt(CHI2_2DOF_95)
        sigma_lever = budget_m / 2 / 2.0 / lever_m
        sigma_yaw = (tolerance_yaw_rad - arm_yaw_error_rad) / 2.0
        return cls(sigma_p, min(sigma_lever, sigma_yaw))


@dataclass(frozen=True)
class LocaliseConfig:
    sensor: Lds01 = LDS01
    thresholds: Thresholds = field(default_factory=Thresholds.from_tolerance)
    gates_m: tuple[float, ...] = (0.12, 0.06, 0.03, 0.015)   # coarse to fine, each iterated to convergence
    gate_sigmas: float = 4.0            # the final gate, in sigmas of each return's noise
    huber_k: float = 1.345              # 95 % efficiency on Gaussian noise
    iterations_per_gate: int = 15
    step_tol: float = 1e-7              # m (and rad): a step this small has converged
    max_incidence_rad: float = math.radians(75.0)
    # a beam passing this close to a corner may hit either side of it (a joint's face or the wall's,
    # ~20 mm apart in range), so it is not used in the fine fit: 4 mm is the corner's offset from a
    # 1° heading error at 0.25 m
    edge_margin_m: float = 0.004
    min_points: int = 20                # returns on features: fewer cannot be checked against each other
    min_inlier_fraction: float = 0.5    # of the valid returns: fewer means the map does not fit
    max_chi2_per_dof: float = 4.0       # residuals twice the sensor's noise: the map does not fit
    max_prior_mahalanobis2: float = CHI2_3DOF_999
    lever_m: float = 0.42               # heading in metres at this lever when comparing directions
    degenerate_ratio: float = 20.0      # weakest/strongest sigma of the scan's information


@dataclass(frozen=True)
class Localisation:
    pose: np.ndarray            # (x_m, y_m, theta_rad) of the scanner in the site frame
    covariance: np.ndarray      # (3, 3), scan and prior combined
    status: str
    reason: str
    points_valid: int           # returns in range
    points_used: int            # returns on map features inside the final gate
    chi2_per_dof: float         # residual variance in units of the sensor's: about 1 when the model fits
    scan_covariance: np.ndarray = field(repr=False)   # (3, 3) from the scans alone (inf when degenerate)
    weak_direction: np.ndarray = field(repr=False)    # (3,) the scan's least constrained (x, y, lever·θ)

    @property
    def good(self) -> bool:
        return self.status == GOOD

    @property
    def sigma_position_m(self) -> float:
        return float(math.sqrt(max(np.linalg.eigvalsh(self.covariance[:2, :2]))))

    @property
    def sigma_heading_rad(self) -> float:
        return float(math.sqrt(self.covariance[2, 2]))


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class _Match:
    residual_m: np.ndarray      # (N,) measured minus predicted range
    jacobian: np.ndarray        # (N, 3) of the residual by (x, y, theta)
    sigma_m: np.ndarray         # (N,) the sensor's range noise
    usable: np.ndarray          # (N,) bool: the beam hits a map feature, not at grazing incidence
    explained: np.ndarray       # (N,) bool: a feature within 4 sigma of the return, usable or not


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.asarray(a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0])


def predict_ranges(pose: np.ndarray, angles_rad: np.ndarray, site: SiteMap) -> tuple[np.ndarray, np.ndarray]:
    """Each beam cast in the map from the scanner at `pose`: (range to the first feature (inf when
    none), the feature's outward unit normal at the hit)."""
    t = np.asarray(pose[:2], float)
    phi = angles_rad + pose[2]
    d = np.column_stack([np.cos(phi), np.sin(phi)])
    n_beams = len(d)
    best = np.full(n_beams, np.inf)
    normal = np.zeros((n_beams, 2))
    a, b, nrm = site.segment_arrays()
    if len(a):
        e = b - a                                                   # (M, 2)
        denom = _cross(d[:, None, :], e[None])                       # (N, M)
        at = a[None] - t                                             # (1, M, 2)
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = _cross(at, e[None]) / denom
            s = _cross(at, d[:, None, :]) / denom
        hit = (np.abs(denom) > 1e-12) & (lam > 0) & (s >= 0) & (s <= 1)
        lam = np.where(hit, lam, np.inf)
        k = np.argmin(lam, axis=1)
        best = lam[np.arange(n_beams), k]
        normal = nrm[k]
    centers, radii = site.post_arrays()
    if len(centers):
        ct = centers[None] - t                                       # (1, P, 2)
        proj = np.einsum("nk,npk->np", d, np.broadcast_to(ct, (n_beams, *ct.shape[1:])))
        disc = proj ** 2 - (np.einsum("pk,pk->p", ct[0], ct[0]) - radii ** 2)[None]
        with np.errstate(invalid="ignore"):
            lam_c = np.where((disc >= 0) & (proj > 0), proj - np.sqrt(np.maximum(disc, 0)), np.inf)
        k = np.argmin(lam_c, axis=1)
        lc = lam_c[np.arange(n_beams), k]
        closer = lc < best
        hit_pt = t + d * np.where(np.isfinite(lc), lc, 0)[:, None]
        n_c = (hit_pt - centers[k]) / radii[k][:, None]
        normal = np.where(closer[:, None], n_c, normal)
        best = np.where(closer, lc, best)
    return best, normal


def _near_corner(pose: np.ndarray, d: np.ndarray, reach_m: np.ndarray, site: SiteMap, margin_m: float) -> np.ndarray:
    """(N,) bool: the beam passes within `margin_m` of a face's end before it reaches `reach_m`."""
    a, b, _ = site.segment_arrays()
    if not len(a):
        return np.zeros(len(d), bool)
    corners = np.concatenate([a, b]) - np.asarray(pose[:2], float)  # (C, 2) from the scanner
    along = d @ corners.T                                             # (N, C)
    across = np.abs(d[:, 0:1] * corners[None, :, 1] - d[:, 1:2] * corners[None, :, 0])
    near = (across < margin_m) & (along > 0) & (along < reach_m[:, None] + margin_m)
    return np.asarray(near.any(axis=1))


def _match(pose: np.ndarray, angles_rad: np.ndarray, ranges_m: np.ndarray, site: SiteMap,
           cfg: LocaliseConfig) -> _Match:
    """Every beam cast in the map at `pose`: the range residual and its Jacobian. A surface with
    normal n hit at range r along d moves the hit by dr = -(n . dt + r n . d(d)) / (n . d)."""
    pred, n = predict_ranges(pose, angles_rad, site)
    phi = angles_rad + pose[2]
    d = np.column_stack([np.cos(phi), np.sin(phi)])
    cos_inc = -np.einsum("nk,nk->n", n, d)                           # > 0 when the face looks at the beam
    usable = np.isfinite(pred) & (cos_inc >= math.cos(cfg.max_incidence_rad))
    usable &= ~_near_corner(pose, d, np.where(usable, pred, 0.0), site, cfg.edge_margin_m)
    safe_cos = np.where(usable, cos_inc, 1.0)
    r = np.where(usable, pred, 0.0)
    d_perp = np.column_stack([-d[:, 1], d[:, 0]])
    # residual = measured - predicted, so its Jacobian is minus the prediction's
    jac = -np.column_stack([n / safe_cos[:, None], r * np.einsum("nk,nk->n", n, d_perp) / safe_cos])
    res = np.where(usable, ranges_m - r, 0.0)
    # the noise at the predicted range: at the measured one, a return that came out long would weigh
    # less where the noise grows with range (past 0.5 m), and the fit would lean short
    sigma = cfg.sensor.sigma_m(np.where(usable, r, ranges_m))
    # near the range limits noise decides whether a return is kept at all (a target at 0.13 m is
    # dropped when it reads under 0.12 m and kept when it reads long): keep clear of them by 3 sigma
    s = cfg.sensor
    usable &= (r > s.range_min_m + 3 * sigma) & (r < s.range_max_m - 3 * sigma)
    explained = np.isfinite(pred) & (np.abs(ranges_m - pred) <= cfg.gate_sigmas * sigma)
    return _Match(np.where(usable, res, 0.0), jac, sigma, usable, explained)


def _match_nearest(pose: np.ndarray, angles_rad: np.ndarray, ranges_m: np.ndarray, site: SiteMap,
                   cfg: LocaliseConfig) -> _Match:
    """Every return tied to its nearest feature facing the scanner (ICP's association): the distance
    to it and its Jacobian. It pulls in features a cast beam would miss from a pose still degrees
    off, so the coarse gates use it; near a joint it can pick the wrong face, so the fine ones cast."""
    t = np.asarray(pose[:2], float)
    phi = angles_rad + pose[2]
    beam = np.column_stack([np.cos(phi), np.sin(phi)])
    q = t + beam * ranges_m[:, None]
    n_pts = len(q)
    rows = np.arange(n_pts)
    best = np.full(n_pts, np.inf)
    res = np.zeros(n_pts)
    grad = np.zeros((n_pts, 2))
    a, b, nrm = site.segment_arrays()
    facing = np.einsum("mk,mk->m", nrm, t - a) > 0
    a, b, nrm = a[facing], b[facing], nrm[facing]
    if len(a):
        e = b - a
        rel = q[:, None, :] - a[None]                                # (N, M, 2)
        u = np.clip(np.einsum("nmk,mk->nm", rel, e) / np.einsum("mk,mk->m", e, e), 0.0, 1.0)
        off = rel - u[..., None] * e[None]
        dist = np.linalg.norm(off, axis=2)
        k = np.argmin(dist, axis=1)
        best = dist[rows, k]
        inside = (u[rows, k] > 0) & (u[rows, k] < 1)
        res = np.where(inside, np.einsum("nk,nk->n", rel[rows, k], nrm[k]), best)
        grad = np.where(inside[:, None], nrm[k], off[rows, k] / np.maximum(best, 1e-12)[:, None])
    centers, radii = site.post_arrays()
    if len(centers):
        rel_c = q[:, None, :] - centers[None]
        dist_c = np.linalg.norm(rel_c, axis=2)
        k = np.argmin(np.abs(dist_c - radii), axis=1)
        r_post = dist_c[rows, k] - radii[k]
        closer = np.abs(r_post) < best
        res = np.where(closer, r_post, res)
        grad = np.where(closer[:, None], rel_c[rows, k] / dist_c[rows, k][:, None], grad)
        best = np.where(closer, np.abs(r_post), best)
    cos_inc = np.abs(np.einsum("nk,nk->n", grad, beam))
    usable = np.isfinite(best) & (cos_inc >= math.cos(cfg.max_incidence_rad))
    dq_dth = np.column_stack([-(q - t)[:, 1], (q - t)[:, 0]])      # d q / d theta
    jac = np.column_stack([grad, np.einsum("nk,nk->n", grad, dq_dth)])
    # the range noise seen along the face's normal
    sigma = cfg.sensor.sigma_m(ranges_m) * np.maximum(cos_inc, math.cos(cfg.max_incidence_rad))
    return _Match(res, jac, sigma, usable, usable & (np.abs(res) <= cfg.gate_sigmas * sigma))


def _stack(scans: list[Scan]) -> tuple[np.ndarray, np.ndarray]:
    """(beam angles in the scanner frame, measured ranges) of every valid return of every scan."""
    ok = [s.valid() for s in scans]
    return (np.concatenate([s.angles_rad[v] for s, v in zip(scans, ok, strict=True)]),
            np.concatenate([s.ranges_m[v] for s, v in zip(scans, ok, strict=True)]))


def _check(prior_pose: np.ndarray, prior_cov: np.ndarray, scans: list[Scan]) -> None:
    if not scans:
        raise LocaliseError("no scans: localise needs at least one")
    if prior_pose.shape != (3,) or not np.all(np.isfinite(prior_pose)):
        raise LocaliseError(f"prior pose must be 3 finite numbers (x_m, y_m, theta_rad), got {prior_pose!r}")
    if prior_cov.shape != (3, 3) or not np.allclose(prior_cov, prior_cov.T) or np.linalg.eigvalsh(prior_cov).min() <= 0:
        raise LocaliseError("prior covariance must be a symmetric positive-definite 3 x 3 matrix")


def localise(scans: list[Scan], site: SiteMap, prior_pose: np.ndarray, prior_cov: np.ndarray,
             cfg: LocaliseConfig | None = None) -> Localisation:
    """The scanner's pose from `scans` (all from one standing pose) against `site`, from the prior."""
    cfg = cfg or LocaliseConfig()
    prior_pose, prior_cov = np.asarray(prior_pose, float), np.asarray(prior_cov, float)
    _check(prior_pose, prior_cov, scans)
    angles, ranges = _stack(scans)
    info_prior = np.linalg.inv(prior_cov)
    x = prior_pose.copy()
    n_valid = len(ranges)
    if n_valid < cfg.min_points:
        return _verdict(x, np.zeros((3, 3)), prior_cov, n_valid, 0, math.nan, TOO_FEW,
                        f"too few points: {n_valid} returns in range (need {cfg.min_points})", cfg, prior_pose)
    levels = [(g, cfg.huber_k, _match_nearest) for g in cfg.gates_m[:-1]]
    levels += [(cfg.gates_m[-1], cfg.huber_k, _match), (0.0, math.inf, _match)]
    for gate_m, huber, match in levels:
        for _ in range(cfg.iterations_per_gate):
            m = match(x, angles, ranges, site, cfg)
            e = m.residual_m / m.sigma_m
            inl = m.usable & (np.abs(m.residual_m) <= np.maximum(gate_m, cfg.gate_sigmas * m.sigma_m))
            if inl.sum() < 3:
                break
            w = np.where(np.abs(e) <= huber, 1.0, huber / np.maximum(np.abs(e), 1e-12)) / m.sigma_m ** 2
            w = np.where(inl, w, 0.0)
            h = (m.jacobian * w[:, None]).T @ m.jacobian + info_prior
            dx_prior = x - prior_pose
            dx_prior[2] = wrap(dx_prior[2])
            g = m.jacobian.T @ (w * m.residual_m) + info_prior @ dx_prior
            step = -np.linalg.solve(h, g)
            x = x + step
            x[2] = wrap(x[2])
            if np.max(np.abs(step)) < cfg.step_tol:
                break
    m = _match(x, angles, ranges, site, cfg)
    inl = m.usable & (np.abs(m.residual_m) <= cfg.gate_sigmas * m.sigma_m)
    n_used = int(inl.sum())
    e = m.residual_m[inl] / m.sigma_m[inl]
    chi2 = float(e @ e / max(n_used - 3, 1))
    jw = m.jacobian[inl] / m.sigma_m[inl][:, None]
    info_scan = jw.T @ jw
    on_map = m.explained
    frac = float(on_map.sum()) / n_valid
    if frac < cfg.min_inlier_fraction:
        return _verdict(x, info_scan, prior_cov, n_valid, n_used, chi2, LOST,
                        f"lost: only {on_map.sum()} of {n_valid} returns ({100 * frac:.0f} %) lie on a map feature "
                        f"(need {100 * cfg.min_inlier_fraction:.0f} %): the map does not fit this scan",
                        cfg, prior_pose)
    if chi2 > cfg.max_chi2_per_dof:
        return _verdict(x, info_scan, prior_cov, n_valid, n_used, chi2, LOST,
                        f"lost: residuals {math.sqrt(chi2):.1f} times the sensor's noise (at most "
                        f"{math.sqrt(cfg.max_chi2_per_dof):.1f}): the map does not fit this scan", cfg, prior_pose)
    if n_used < cfg.min_points:
        return _verdict(x, info_scan, prior_cov, n_valid, n_used, chi2, TOO_FEW,
                        f"too few points on features: {n_used} (need {cfg.min_points})", cfg, prior_pose)
    return _verdict(x, info_scan, prior_cov, n_valid, n_used, chi2, GOOD, "", cfg, prior_pose)


def _direction_text(v: np.ndarray) -> str:
    if abs(v[2]) > np.linalg.norm(v[:2]):
        return "heading (a turn about the scanner)"
    d = v[:2] / np.linalg.norm(v[:2])
    d = np.round(d if d[np.argmax(np.abs(d))] > 0 else -d, 2) + 0.0      # + 0.0: no "-0.00"
    return f"position along ({d[0]:.2f}, {d[1]:.2f}) in the site frame"


def _verdict(x: np.ndarray, info_scan: np.ndarray, prior_cov: np.ndarray, n_valid: int, n_used: int, chi2: float,
             status: str, reason: str, cfg: LocaliseConfig, prior_pose: np.ndarray) -> Localisation:
    """Covariances, the weakest direction, and the checks that need them (degenerate, prior, uncertain)."""
    scale = np.diag([1.0, 1.0, 1.0 / cfg.lever_m])       # (x, y, lever·θ) -> (x, y, θ)
    scaled = scale @ info_scan @ scale                    # information in metres at the lever
    lam, vec = np.linalg.eigh(scaled)
    weak = vec[:, 0]
    ok_chi2 = chi2 if math.isfinite(chi2) else 1.0
    if lam[0] > 1e-12 * lam[-1]:
        scan_cov = np.linalg.inv(info_scan) * max(ok_chi2, 1e-9)
        info = np.linalg.inv(scan_cov) + np.linalg.inv(prior_cov)
    else:
        scan_cov = np.full((3, 3), np.inf)
        info = info_scan / max(ok_chi2, 1e-9) + np.linalg.inv(prior_cov)
    cov = np.linalg.inv(info)
    loc = Localisation(x, cov, status, reason, n_valid, n_used, chi2, scan_cov, weak)
    if status != GOOD:
        return loc
    th = cfg.thresholds
    sig_weak = math.sqrt(ok_chi2 / lam[0]) if lam[0] > 1e-12 * lam[-1] else math.inf
    sig_strong = math.sqrt(ok_chi2 / lam[-1])
    if sig_weak > cfg.degenerate_ratio * sig_strong and sig_weak > th.sigma_position_m:
        how = (f"sigma {sig_weak * 1e3:.1f} mm from the scan alone, {sig_weak / sig_strong:.0f} times the best "
               f"direction's" if math.isfinite(sig_weak) else "no information from the scan at all")
        why = (f"geometry degenerate: the scan leaves the {_direction_text(weak)} unconstrained ({how}): "
               f"bring a feature across it into view, e.g. a post or a wall end")
        return replace(loc, status=DEGENERATE, reason=why)
    d = x - prior_pose
    d[2] = wrap(d[2])
    m2 = float(d @ np.linalg.solve(prior_cov + scan_cov, d))
    if m2 > cfg.max_prior_mahalanobis2:
        why = (f"too far from the prior: {np.linalg.norm(d[:2]) * 1e3:.1f} mm and {math.degrees(d[2]):.2f} deg "
               f"from odometry (Mahalanobis^2 {m2:.1f} > {cfg.max_prior_mahalanobis2:.1f}): a wrong match or a "
               f"slipped wheel; re-measure")
        return replace(loc, status=FAR, reason=why)
    if loc.sigma_position_m > th.sigma_position_m or loc.sigma_heading_rad > th.sigma_heading_rad:
        why = (f"uncertain: sigma {loc.sigma_position_m * 1e3:.2f} mm and {math.degrees(loc.sigma_heading_rad):.3f} "
               f"deg (need {th.sigma_position_m * 1e3:.2f} mm and {math.degrees(th.sigma_heading_rad):.3f} deg): "
               f"take more scans")
        return replace(loc, status=UNCERTAIN, reason=why)
    return loc

