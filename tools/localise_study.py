"""mason localise-study: how well the LDS-01 localises the base near a wall, over seeded poses.

The site: the default wall with three courses, the scan plane inside the second course (22.5 mm),
the feeder's two housings and two 25 mm fiducial posts; the scanner on a stand-in base in MuJoCo
(services/sim/lidar.py). For every seeded pose near the nominal station, the odometry prior is drawn
from its covariance, K scans are taken standing, and the localiser (services/planner/localise.py)
estimates the pose; the errors against the truth are set against the predicted sigma. Writes
study.json (every number docs/localisation.md quotes) and study.png into --out.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import mujoco
import numpy as np

from services.planner.localise import Localisation, LocaliseConfig, localise, wrap
from services.sim.lidar import Lidar, site_scene_xml
from shared.config import ROOT
from shared.site import SiteMap, posts_at, site_map
from shared.wall import WallSpec, load_spec
from tools.lib.plot import COLORS, Figure, Series

SCAN_HEIGHT_M = 0.0225
POST_CENTERS_M = [(0.15, 0.40), (0.15, -0.40)]   # clear of the housings' shadows
NOMINAL = np.array([-0.05, 0.0, 0.0])                  # scanner 0.25 m in front of the wall's face
SPREAD = np.array([0.03, 0.03, math.radians(5.0)])     # the stations drawn around it, uniform
ODOMETRY_SIGMA = np.array([0.02, 0.02, math.radians(2.0)])
SCANS = (1, 4, 16, 64)


def study_spec() -> WallSpec:
    spec = load_spec()
    return dataclasses.replace(spec, wall=dataclasses.replace(spec.wall, courses=3))


Rows = dict[int, list[tuple[np.ndarray, Localisation]]]


def run(n_poses: int, scans: Sequence[int], seed: int) -> tuple[dict[str, object], Rows]:
    """Every pose at every scan count: the summary and the raw (error, estimate) pairs."""
    spec = study_spec()
    posts = posts_at(POST_CENTERS_M)
    smap = site_map(spec, SCAN_HEIGHT_M, posts)
    model = mujoco.MjModel.from_xml_string(site_scene_xml(spec, posts, tuple(NOMINAL), SCAN_HEIGHT_M))
    data = mujoco.MjData(model)
    lidar = Lidar(model, "base_scan", exclude_root="base", seed=seed)
    cfg = LocaliseConfig()
    prior_cov = np.diag(ODOMETRY_SIGMA ** 2)
    rng = np.random.default_rng(seed)
    raw: Rows = {k: [] for k in scans}
    t0 = time.perf_counter()
    for _ in range(n_poses):
        true = NOMINAL + rng.uniform(-1, 1, 3) * SPREAD
        prior = true + rng.normal(0, 1, 3) * ODOMETRY_SIGMA
        data.qpos[:3] = [true[0], true[1], 0.0]
        data.qpos[3:7] = [math.cos(true[2] / 2), 0, 0, math.sin(true[2] / 2)]
        mujoco.mj_kinematics(model, data)
        taken = [lidar.scan(data) for _ in range(max(scans))]
        for k in scans:
            est = localise(taken[:k], smap, prior, prior_cov, cfg)
            e = est.pose - true
            e[2] = wrap(e[2])
            raw[k].append((e, est))
    summary: dict[str, object] = {
        "site": {"wall": "default wall.toml, 3 courses", "scan_height_m": SCAN_HEIGHT_M, "posts_m": POST_CENTERS_M,
                 "post_radius_m": posts[0].radius_m, "nominal_scanner_pose": NOMINAL.tolist(),
                 "spread": SPREAD.tolist(), "odometry_sigma": ODOMETRY_SIGMA.tolist()},
        "thresholds": {"sigma_position_mm": cfg.thresholds.sigma_position_m * 1e3,
                       "sigma_heading_deg": math.degrees(cfg.thresholds.sigma_heading_rad)},
        "poses": n_poses, "seed": seed, "wall_time_s": round(time.perf_counter() - t0, 1),
        "by_scans": {str(k): _stats(raw[k], cfg) for k in scans},
    }
    # sigma falls as 1/sqrt(scans) on a standing base: from the most scans taken, how many the median
    # station needs to bring each sigma under its threshold
    k = max(scans)
    sig_p = np.median([est.sigma_position_m for _, est in raw[k]])
    sig_h = np.median([est.sigma_heading_rad for _, est in raw[k]])
    need_p = k * (sig_p / cfg.thresholds.sigma_position_m) ** 2
    need_h = k * (sig_h / cfg.thresholds.sigma_heading_rad) ** 2
    summary["scans_for_thresholds_median"] = {"position": math.ceil(need_p), "heading": math.ceil(need_h),
                                              "seconds_at_5_hz": round(float(max(need_p, need_h)) / 5.0, 1)}
    return summary, raw


def _stats(rows: list[tuple[np.ndarray, Localisation]], cfg: LocaliseConfig) -> dict[str, object]:
    err = np.array([e for e, _ in rows])
    pos_mm = np.linalg.norm(err[:, :2], axis=1) * 1e3
    head_deg = np.degrees(np.abs(err[:, 2]))
    sig_p = np.array([est.sigma_position_m for _, est in rows]) * 1e3
    sig_h = np.degrees([est.sigma_heading_rad for _, est in rows])
    nees = np.array([float(e @ np.linalg.solve(est.covariance, e)) for e, est in rows])
    statuses: dict[str, int] = {}
    for _, est in rows:
        statuses[est.status] = statuses.get(est.status, 0) + 1
    th = cfg.thresholds
    return {
        "position_error_mm": {"median": _r(np.median(pos_mm)), "p95": _r(np.percentile(pos_mm, 95)),
                              "max": _r(pos_mm.max())},
        "heading_error_deg": {"median": _r(np.median(head_deg), 4), "p95": _r(np.percentile(head_deg, 95), 4),
                              "max": _r(head_deg.max(), 4)},
        "predicted_sigma_position_mm_median": _r(np.median(sig_p)),
        "predicted_sigma_heading_deg_median": _r(np.median(sig_h), 4),
        "x_error_mean_mm": _r(err[:, 0].mean() * 1e3), "y_error_mean_mm": _r(err[:, 1].mean() * 1e3),
        "nees_mean": _r(nees.mean()), "nees_median": _r(np.median(nees)),
        "within_thresholds": int(np.sum((sig_p <= th.sigma_position_m * 1e3)
                                        & (sig_h <= math.degrees(th.sigma_heading_rad)))),
        "chi2_per_dof_median": _r(np.median([est.chi2_per_dof for _, est in rows])),
        "points_used_median": int(np.median([est.points_used for _, est in rows])),
        "status": statuses,
    }


def _r(v: float, nd: int = 3) -> float:
    return round(float(v), nd)


def _map_series(smap: SiteMap) -> list[Series]:
    out = [Series("map" if i == 0 else "", np.array([s.a_m[0], s.b_m[0]]), np.array([s.a_m[1], s.b_m[1]]),
                  (60, 60, 60)) for i, s in enumerate(smap.segments)]
    a = np.linspace(0, 2 * math.pi, 40)
    for p in smap.posts:
        out.append(Series("", p.center_m[0] + p.radius_m * np.cos(a), p.center_m[1] + p.radius_m * np.sin(a),
                          (60, 60, 60)))
    return out


def plot(raw: Rows, summary: dict[str, object], path: Path,
         seed: int) -> None:
    spec = study_spec()
    posts = posts_at(POST_CENTERS_M)
    smap = site_map(spec, SCAN_HEIGHT_M, posts)
    model = mujoco.MjModel.from_xml_string(site_scene_xml(spec, posts, tuple(NOMINAL), SCAN_HEIGHT_M))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    scan = Lidar(model, "base_scan", exclude_root="base", seed=seed).scan(data)
    est = localise([scan], smap, NOMINAL, np.diag(ODOMETRY_SIGMA ** 2))
    ok = scan.valid()
    phi = scan.angles_rad[ok] + est.pose[2]
    px = est.pose[0] + scan.ranges_m[ok] * np.cos(phi)
    py = est.pose[1] + scan.ranges_m[ok] * np.sin(phi)
    fig = Figure(2, 2, "Localisation from the LDS-01: a 3-course wall, two 25 mm posts, the feeder housings",
                 panel_px=(620, 420))
    fig.panel(0, 0, "one scan (returns at the estimated pose) on the site map", "x (m)", "y",
              _map_series(smap) + [Series("returns", px, py, COLORS[3], markers=True, line=False),
                                   Series("scanner", np.array([est.pose[0]]), np.array([est.pose[1]]), COLORS[0],
                                          markers=True, line=False)], equal=True)
    k1 = min(raw)
    err = np.array([e for e, _ in raw[k1]]) * 1e3
    cov = np.median(np.array([est.covariance[:2, :2] for _, est in raw[k1]]), axis=0) * 1e6
    lam, vec = np.linalg.eigh(cov)
    a = np.linspace(0, 2 * math.pi, 90)
    ell = vec @ (np.sqrt(5.991 * lam)[:, None] * np.vstack([np.cos(a), np.sin(a)]))
    fig.panel(1, 0, f"position error, {k1} scan per pose, with the median predicted 95 % ellipse",
              "x error (mm)", "y (mm)",
              [Series(f"{len(err)} poses", err[:, 0], err[:, 1], COLORS[0], markers=True, line=False),
               Series("predicted 95 %", ell[0], ell[1], COLORS[3])], equal=True)
    by = summary["by_scans"]
    assert isinstance(by, dict)
    ks = np.array(sorted(raw), float)
    th = summary["thresholds"]
    assert isinstance(th, dict)
    lk = np.log2(ks)
    panels = (("position", "position_error_mm", "predicted_sigma_position_mm_median", "mm", "sigma_position_mm",
               "predicted sigma (worst direction)"),
              ("heading", "heading_error_deg", "predicted_sigma_heading_deg_median", "deg", "sigma_heading_deg",
               "predicted sigma"))
    for row, (what, error, sigma, unit, threshold, sigma_label) in enumerate(panels):
        p95 = np.array([by[str(int(k))][error]["p95"] for k in ks])
        med = np.array([by[str(int(k))][error]["median"] for k in ks])
        sig = np.array([by[str(int(k))][sigma] for k in ks])
        fig.panel(row, 1, f"{what}: measured error and predicted sigma against scans taken", "log2(scans)", unit,
                  [Series("error median", lk, med, COLORS[0], markers=True),
                   Series("error 95th percentile", lk, p95, COLORS[1], markers=True),
                   Series(sigma_label, lk, sig, COLORS[2], markers=True),
                   Series("threshold sigma", lk, np.full(len(lk), th[threshold]), COLORS[3])])
    fig.save(path)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="mason localise-study", description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=200, help="seeded stations (default 200)")
    ap.add_argument("--scans", type=int, nargs="+", default=list(SCANS), help="scan counts per station")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "localisation")
    args = ap.parse_args(argv)
    if args.poses < 2 or min(args.scans) < 1:
        ap.error("--poses must be at least 2 and every --scans count at least 1")
    args.out.mkdir(parents=True, exist_ok=True)
    summary, raw = run(args.poses, sorted(set(args.scans)), args.seed)
    (args.out / "study.json").write_text(json.dumps(summary, indent=2) + "\n")
    plot(raw, summary, args.out / "study.png", args.seed)
    print(json.dumps(summary["by_scans"], indent=2))
    print("scans the median station needs:", summary["scans_for_thresholds_median"])
    print(f"wrote {args.out / 'study.json'} and {args.out / 'study.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
