"""The randomized scene generator (truth, families, SR300 artefacts) and the randomized benchmark.

Frames are rendered by MuJoCo (headless GL, as the other simulator tests). Camera
frame = OpenCV optical frame, metres; a frame is a function of (seed, step).
"""

from __future__ import annotations

import argparse
import itertools
import json

import cv2
import numpy as np
import pytest

from drivers.mujoco.depth_noise import DepthNoiseParams
from drivers.types import DEFAULT_TARGET
from servo_app.bench import perception as bench
from servo_app.bench import perception_random as pr
from servo_app.bench import random_scenes as rs
from servo_app.bench.random_scenes.planner import _Planner

BLOCK_RG = rs.rg_chromaticity(np.asarray(DEFAULT_TARGET.color_rgb))


@pytest.fixture(scope="module")
def gen():
    g = rs.RandomSceneGenerator()
    yield g
    g.close()


@pytest.fixture(scope="module")
def plain():
    """Top-down views from 0.25-0.3 m, no clutter, no motion blur: the artefacts are easy to locate."""
    params = rs.RandomSceneParams(
        max_tilt_deg=4.0, distance_m=(0.25, 0.3), max_clutter=0, similar_probability=0.0, blur_fraction=0.0
    )
    g = rs.RandomSceneGenerator(params=params)
    yield g
    g.close()


def _seed_of(family: str, k: int = 0, has_block: bool = True) -> int:
    """The k-th seed of ``family`` (with or without the block at the default fraction)."""
    seeds = [
        s
        for s in range(2000)
        if rs.family_of(s) == family
        and rs.has_block_for(s, rs.RandomSceneParams().no_block_fraction) == has_block
    ]
    return seeds[k]


def _hull(rf: rs.RandomFrame) -> np.ndarray:
    """Bool mask of the convex hull of the block's projected corners (the silhouette of a box)."""
    uv = rs.block_corners_px(rf.T_camera_object, DEFAULT_TARGET.size, rf.frame.intrinsics)
    m = np.zeros(rf.mask.shape, np.uint8)
    cv2.fillConvexPoly(m, cv2.convexHull(np.round(uv * 16).astype(np.int32)), 1, cv2.LINE_8, shift=4)
    return m.astype(bool)


def _shift(mask: np.ndarray, dx: int, dy: int) -> np.ndarray:
    """``mask`` moved by (dx, dy) px (depth pixel (u, v) shows colour pixel (u - dx, v - dy))."""
    out = np.zeros_like(mask)
    h, w = mask.shape
    out[max(dy, 0) : h + min(dy, 0), max(dx, 0) : w + min(dx, 0)] = mask[
        max(-dy, 0) : h - max(dy, 0), max(-dx, 0) : w - max(dx, 0)
    ]
    return out


# -- determinism ------------------------------------------------------------------------------
def test_same_seed_gives_identical_frames_and_truth(gen) -> None:
    a = gen.sequence(11, 2)
    gen.sequence(12, 1)  # another scene in between
    b = gen.sequence(11, 3)  # longer: the first two frames must not change
    for x, y in zip(a, b[:2], strict=False):
        assert np.array_equal(x.frame.color, y.frame.color)
        assert np.array_equal(x.frame.depth, y.frame.depth, equal_nan=True)
        assert np.array_equal(x.mask, y.mask)
        assert np.array_equal(x.T_camera_object, y.T_camera_object)
        assert x.frame.intrinsics == y.frame.intrinsics
        assert json.dumps(x.meta, sort_keys=True) == json.dumps(y.meta, sort_keys=True)
    assert not np.array_equal(a[0].frame.color, a[1].frame.color)  # re-rendered after a camera step
    other = gen.frame(18)
    assert not np.array_equal(other.frame.color, a[0].frame.color)


def test_sequence_steps_are_servo_like(gen) -> None:
    from drivers.transforms import pose_error

    seq = gen.sequence(_seed_of("grey", 1), 4)
    assert [f.step for f in seq] == [0, 1, 2, 3]
    assert [f.frame.t_host for f in seq] == pytest.approx([0.0, 1 / 30, 2 / 30, 3 / 30])
    for prev, cur in itertools.pairwise(seq):
        # T_camera_object changes by the inverse of the camera step (block static)
        dt, dr = pose_error(np.linalg.inv(prev.T_camera_object), np.linalg.inv(cur.T_camera_object))
        assert 1.0 <= dt * 1e3 <= 8.0
        assert 0.1 <= np.degrees(dr) <= 1.5
    K = seq[0].frame.intrinsics
    assert 615.0 <= K.fx <= 620.0 and abs(K.fy / K.fx - 1) <= 0.002
    assert abs(K.cx - 319.5) <= 4.0 and abs(K.cy - 239.5) <= 4.0


# -- families ---------------------------------------------------------------------------------
def _table_rg(rf: rs.RandomFrame) -> np.ndarray:
    """Median rg-chromaticity of the frame outside the block (mostly table)."""
    pixels = rf.frame.color[~rf.mask].astype(float)
    return np.median(rs.rg_chromaticity(pixels), axis=0)


def test_pinkish_wood_is_close_to_the_block_colour_and_grey_is_not(gen) -> None:
    rng = np.random.default_rng(3)
    texture, _ = rs.table_texture(rng, "wood_pinkish")
    d_tex = np.linalg.norm(np.median(rs.rg_chromaticity(texture.reshape(-1, 3)), axis=0) - BLOCK_RG)
    assert 0.035 <= d_tex <= 0.095
    pink = [np.linalg.norm(_table_rg(gen.frame(_seed_of("wood_pinkish", k))) - BLOCK_RG) for k in range(3)]
    grey = [np.linalg.norm(_table_rg(gen.frame(_seed_of("grey", k))) - BLOCK_RG) for k in range(3)]
    assert np.median(pink) < 0.1
    assert np.median(grey) > 0.1
    light = [np.linalg.norm(_table_rg(gen.frame(_seed_of("wood_light", k))) - BLOCK_RG) for k in range(3)]
    assert np.median(light) > np.median(pink) + 0.03


def test_every_family_has_its_own_texture() -> None:
    tiles = {f: rs.table_texture(np.random.default_rng(5), f)[0] for f in rs.FAMILIES}
    for f, img in tiles.items():
        assert img.shape == (rs.TEXTURE_PX, rs.TEXTURE_PX, 3) and img.dtype == np.uint8
        assert img.std() > 1.0, f  # not a flat colour
    means = {f: img.reshape(-1, 3).mean(axis=0) for f, img in tiles.items()}
    assert np.linalg.norm(means["white"] - means["grey"]) > 20
    assert means["wood_red_brown"][0] - means["wood_red_brown"][2] > 60  # red, not grey
    with pytest.raises(ValueError, match="unknown scene family"):
        rs.table_texture(np.random.default_rng(0), "marble")


def test_colour_temperature_conversion() -> None:
    warm, cool = rs.kelvin_to_rgb(2700), rs.kelvin_to_rgb(6500)
    assert warm[0] > warm[1] > warm[2]
    assert np.ptp(cool) < 0.1
    y = np.array([0.2126, 0.7152, 0.0722])
    assert y @ warm == pytest.approx(1.0) and y @ cool == pytest.approx(1.0)


# -- depth artefacts --------------------------------------------------------------------------
def _draw(**kw) -> rs.DepthDraw:
    base = dict(
        scale_error=0.0,
        noise=DepthNoiseParams(sigma_0=0.0, sigma_k=0.0, edge_threshold=1e6, dropout=0.0),
        edge_threshold_m=0.01,
        edge_dilate_px=1,
        hole_fraction=0.5,
        flying_fraction=0.4,
        dropout=0.0,
        dark_dropout=0.0,
        baseline_m=0.03,
        shift_px=(0, 0),
    )
    return rs.DepthDraw(**(base | kw))


def test_sr300_depth_on_a_step() -> None:
    """A 0.3 m square in front of a 0.5 m wall: holes and flying pixels at its edge, the IR shadow
    on its left (projector on camera +x), the scale error, the quantisation and the shift."""
    h, w, fx = 120, 160, 617.0
    z = np.full((h, w), 0.5, np.float32)
    z[40:80, 60:100] = 0.3
    field = np.random.default_rng(0).standard_normal((h + 64, w + 64), dtype=np.float32)

    def run(shift: tuple[int, int]) -> tuple[np.ndarray, dict]:
        rng = np.random.default_rng(1)
        return rs.sr300_depth(z, fx, _draw(scale_error=0.01, shift_px=shift), rng, rs.WindowBank(field, rng))

    out, stats = run((0, 0))
    band = np.zeros((h, w), bool)
    band[38:82, 58:102] = True
    band[42:78, 62:98] = False
    assert np.isnan(out[band]).mean() > 0.3
    finite = out[band & np.isfinite(out)]
    flying = finite[(finite > 0.3 * 1.01 + 1e-3) & (finite < 0.5 * 1.01 - 1e-3)]
    assert flying.size > 20 and stats["flying_px"] >= flying.size
    # shadow: fx b (1/0.3 - 1/0.5) = 24.7 px wide, left of the square, nowhere on the right
    width = fx * 0.03 * (1 / 0.3 - 1 / 0.5)
    assert np.isnan(out[45:75, 62 - int(width) + 2 : 57]).all()
    assert np.isfinite(out[45:75, 104:130]).all()
    assert stats["ir_shadow_px"] == pytest.approx(40 * width, rel=0.1)
    # scale error and 1/8 mm quantisation (axial noise off here)
    assert np.nanmedian(out[45:75, 65:95]) == pytest.approx(0.303, abs=2e-4)
    q = out[np.isfinite(out)] / 0.000125
    assert np.allclose(q, np.round(q), atol=0.02)
    # the shift moves the whole depth image: depth pixel (u, v) shows colour pixel (u - dx, v - dy)
    got, _ = run((2, -1))
    assert np.array_equal(got[:-1, 2:], out[1:, :-2], equal_nan=True)
    assert np.isnan(got[:, :2]).all() and np.isnan(got[-1]).all()


def test_rendered_frames_have_the_sensor_artefacts(plain) -> None:
    for seed in (1, 3, 8):
        rf = plain.frame(seed)
        assert rf.T_camera_object is not None
        meta, depth = rf.meta, rf.frame.depth
        dx, dy = meta["misregistration_px"]
        assert 1 <= max(abs(dx), abs(dy)) <= 2
        assert abs(meta["depth_scale_error"]) <= 0.01
        art = meta["depth_artefacts"]
        assert art["flying_px"] > 0 and art["edge_holes_px"] > 0 and art["ir_shadow_px"] > 0
        mask = _shift(rf.mask, dx, dy)  # the block where the depth image shows it
        kernel = np.ones((3, 3), np.uint8)
        edge = cv2.dilate(mask.astype(np.uint8), kernel, iterations=2).astype(bool) & ~cv2.erode(
            mask.astype(np.uint8), kernel, iterations=2
        ).astype(bool)
        far = ~cv2.dilate(mask.astype(np.uint8), kernel, iterations=20).astype(bool)
        assert np.isnan(depth[edge]).mean() > 10 * np.isnan(depth[far]).mean()
        # IR shadow: invalid band beside the block on the image's left (projector on +x)
        rows = np.flatnonzero(mask.any(axis=1))[5:-5]
        left = right = 0.0
        for v in rows:
            cols = np.flatnonzero(mask[v])
            left += np.isnan(depth[v, cols[0] - 7 : cols[0] - 3]).mean()
            right += np.isnan(depth[v, cols[-1] + 4 : cols[-1] + 8]).mean()
        assert left / len(rows) > 0.6 and right / len(rows) < 0.2
        # the block's top face reads (1 + scale error) x its true depth
        T = rf.T_camera_object
        # the face most squarely toward the camera (the top one, seen from above)
        i = int(np.argmax(np.abs(T[2, :3])))
        n = -np.sign(T[2, i]) * T[:3, i]
        p = T[:3, 3] + n * DEFAULT_TARGET.size[i] / 2
        inner = cv2.erode(mask.astype(np.uint8), kernel, iterations=6).astype(bool)
        v, u = np.nonzero(inner & np.isfinite(depth))
        K = rf.frame.intrinsics
        rays = np.stack([(u - dx - K.cx) / K.fx, (v - dy - K.cy) / K.fy, np.ones_like(u, float)], axis=1)
        z_true = (n @ p) / (rays @ n)
        ratio = np.median(depth[v, u] / z_true)
        assert ratio == pytest.approx(1 + meta["depth_scale_error"], abs=1.5e-3)


def test_misregistration_is_the_reported_shift(plain) -> None:
    rf = plain.frame(5)
    z = rf.frame.depth
    near = np.isfinite(z) & (z < np.nanmedian(z) - 0.02)  # the block, in the depth image
    best = max(
        ((dx, dy) for dx in range(-3, 4) for dy in range(-3, 4)),
        key=lambda s: (
            np.count_nonzero(near & _shift(rf.mask, *s)) - np.count_nonzero(near & ~_shift(rf.mask, *s))
        ),
    )
    assert list(best) == rf.meta["misregistration_px"]


# -- truth ------------------------------------------------------------------------------------
def test_truth_mask_agrees_with_the_truth_pose(gen) -> None:
    checked = unoccluded = 0
    for seed in range(14):
        rf = gen.frame(seed)
        if rf.T_camera_object is None:
            continue
        checked += 1
        hull = _hull(rf)
        grown = cv2.dilate(hull.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        assert np.count_nonzero(rf.mask & ~grown) == 0
        uv = rs.block_corners_px(rf.T_camera_object, DEFAULT_TARGET.size, rf.frame.intrinsics)
        assert uv.min() >= 0 and uv[:, 0].max() < 640 and uv[:, 1].max() < 480  # fully inside the image
        vis = rf.meta["visible_fraction"]
        assert vis >= 0.85
        assert np.count_nonzero(rf.mask) == pytest.approx(vis * np.count_nonzero(hull), rel=0.05, abs=30)
        if vis > 0.999:
            unoccluded += 1
            iou = np.count_nonzero(rf.mask & hull) / np.count_nonzero(rf.mask | hull)
            assert iou > 0.95
        assert rf.meta["occluded"] == (vis < 0.98)
    assert checked >= 10 and unoccluded >= 5


@pytest.mark.slow
def test_clutter_includes_same_colour_objects_touching_and_occluders(gen) -> None:
    planner = _Planner(rs.RandomSceneParams(), DEFAULT_TARGET)
    plans = [planner.plan(s, rs.family_of(s), True) for s in range(200)]
    kinds = {(g.kind, g.role) for pl in plans for g in pl.clutter}
    assert {("box", "similar"), ("cylinder", "similar"), ("sphere", "similar"), ("box", "other")} <= kinds
    assert np.mean([any(g.role == "similar" for g in pl.clutter) for pl in plans]) > 0.4
    assert np.mean([any(g.touching for g in pl.clutter) for pl in plans]) > 0.1
    assert np.mean([any(g.occluder for g in pl.clutter) for pl in plans]) > 0.15
    assert max(len(pl.clutter) for pl in plans) == 6 and min(len(pl.clutter) for pl in plans) == 0
    occluded = 0
    for seed in range(30):
        meta = gen.frame(seed).meta
        occluded += meta["occluded"]
        assert 0 <= len(meta["clutter"]) <= 6
        for c in meta["clutter"]:
            if c["role"] == "similar":
                assert np.abs(np.subtract(c["rgb"], DEFAULT_TARGET.color_rgb)).max() <= 12
    assert occluded >= 2


def test_no_block_frames(gen) -> None:
    p = rs.RandomSceneParams()
    without = [s for s in range(300) if not rs.has_block_for(s, p.no_block_fraction)]
    assert len(without) == pytest.approx(30, abs=3)
    seq = gen.sequence(without[0], 2)
    for rf in seq:
        assert rf.T_camera_object is None
        assert not rf.mask.any()
        assert rf.meta["has_block"] is False
        assert np.isfinite(rf.frame.depth).mean() > 0.5
    forced = gen.frame(3, has_block=False)
    assert forced.T_camera_object is None and not forced.mask.any()


# -- the benchmark ----------------------------------------------------------------------------
def test_split_seeds_never_overlap_and_cover_the_families() -> None:
    plan, notes = pr.plan_sequences("heldout", 500, 3)
    seeds = [s for s, _ in plan]
    assert sum(n for _, n in plan) == 500 and min(seeds) >= 1000 and not notes
    per_family = np.bincount([s % len(rs.FAMILIES) for s in seeds for _ in range(1)], minlength=7)
    assert per_family.max() - per_family.min() <= 1
    tuning, notes = pr.plan_sequences("tuning", 500, 3)
    assert max(s for s, _ in tuning) < 100 and notes  # only 100 seeds: capped, and said so
    assert not set(seeds) & {s for s, _ in tuning}


def _bench_args(*extra: str) -> argparse.Namespace:
    ap = argparse.ArgumentParser()
    bench.add_arguments(ap)
    return ap.parse_args(["--scenes", "randomized", *extra])


def _check_counts(s: dict) -> None:
    total = s["success"] + s["inaccurate"] + s["wrong_found"] + s["not_found"] + s["rejected"]
    assert total == s["frames"]
    assert s["phantoms"] <= s["wrong_found"] and s["block_frames"] + s["no_block_frames"] == s["frames"]
    if s["block_frames"]:
        assert s["success_rate"] == pytest.approx(s["success"] / s["block_frames"], abs=1e-4)


@pytest.mark.slow
def test_randomized_bench_end_to_end(tmp_path) -> None:
    args = _bench_args(
        "--split", "tuning", "--frames", "28", "--sequence-length", "2", "--estimators", "hsv",
        "--in-process", "--dump", str(tmp_path), "--dump-max", "2",
    )  # fmt: skip
    doc = bench.run(args)
    json.dumps(doc)  # JSON-serialisable as the bench command prints it
    assert doc["scenes"] == "randomized" and doc["split"] == "tuning" and doc["frames"] == 28
    assert doc["sequences"] == 14 and doc["sequence_length"] == 2
    assert doc["seeds"]["used"] == list(range(14)) and doc["seeds"]["no_block"] == [9]
    r = doc["tuning"]["hsv"]
    _check_counts(r)
    assert r["frames"] == 28 and r["no_block_frames"] == 2
    assert r["phantoms"] + r["rejected"] == 2
    assert set(r["families"]) == set(rs.FAMILIES)
    for fam in r["families"].values():
        _check_counts(fam)
        assert fam["frames"] == 4 and sum(fam["reasons"].values()) == fam["not_found"]
    for key in ("success", "wrong_found", "phantoms", "not_found", "frames"):
        assert sum(f[key] for f in r["families"].values()) == r[key]
    assert (
        set(r["cold"]["latency_ms"]) == {"n", "median", "p99", "max"} and r["cold"]["latency_ms"]["n"] == 14
    )
    assert r["tracking"]["latency_ms"]["n"] == 14 and "p99" in r["tracking"]["latency_ms"]
    assert sum(r["reasons"].values()) == r["not_found"]
    assert "median" in r["errors_mm"] and "median" in r["errors_deg"]
    m = doc["machine"]
    assert m["cores"] >= 1 and len(m["load_average_before"]) == 3 and len(m["load_average_after"]) == 3
    dumped = sorted(tmp_path.glob("*.json"))
    assert len(dumped) == sum(doc["dump"]["frames"].values()) <= 2
    for j in dumped:
        truth = json.loads(j.read_text())
        assert {"family", "seed", "step", "T_camera_object", "meta", "result"} <= set(truth)
        depth = cv2.imread(str(j.with_name(j.stem + "_depth.png")), cv2.IMREAD_UNCHANGED)
        assert depth.dtype == np.uint16 and depth.shape == (480, 640)
        assert cv2.imread(str(j.with_name(j.stem + "_color.png"))).shape == (480, 640, 3)


@pytest.mark.slow
def test_randomized_bench_runs_in_a_single_threaded_worker(monkeypatch) -> None:
    for var in pr.THREAD_VARS:
        monkeypatch.delenv(var, raising=False)
    doc = bench.run(_bench_args("--split", "heldout", "--frames", "1", "--estimators", "rgbd"))
    assert doc["machine"]["worker"].startswith("spawned")
    assert all(v == "1" for v in doc["machine"]["threads_env"].values())
    assert doc["seeds"]["used"][0] >= 1000
    _check_counts(doc["heldout"]["rgbd"])
