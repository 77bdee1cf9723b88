"""capfloor.data against real LeRobot v3 datasets written with lerobot's own writer."""

from __future__ import annotations

import numpy as np
import pytest
from _tiny import INSTRUCTIONS, TinyTaskSet, frame_value, write_tiny_dataset

from capfloor.common.errors import CapfloorError
from capfloor.data import Prefetcher, WindowSampler, load_demos, resolve_views
from capfloor.data import frames as data_frames

LENGTHS = (12, 7, 15)


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("ds") / "tiny", lengths=LENGTHS)


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CAPFLOOR_CACHE", str(tmp_path / "cache"))


def test_frames_decoded_once_into_a_reused_cache(tiny_root, monkeypatch):
    demos = load_demos(tiny_root, TinyTaskSet(), image_size=36, progress=False)
    n = sum(LENGTHS)
    assert demos.frames.shape == (n, 2, 3, 36, 36) and demos.frames.dtype == np.uint8
    assert isinstance(demos.frames, np.memmap)
    want = np.array([frame_value(e, f) for e, length in enumerate(LENGTHS) for f in range(length)])
    got = demos.frames[:, 0].reshape(n, -1).mean(1)
    assert np.abs(got - want).max() < 4  # AV1 is lossy; flat frames survive within a few levels
    assert np.abs(demos.frames[:, 1].reshape(n, -1).mean(1) - (255 - want)).max() < 4
    np.testing.assert_array_equal(demos.state[:, 0], np.arange(n))  # rows in dataset order

    def no_rebuild(*args, **kwargs):
        raise AssertionError("the cache was rebuilt")

    monkeypatch.setattr(data_frames, "_build_cache", no_rebuild)
    again = load_demos(tiny_root, TinyTaskSet(), image_size=36, progress=False)
    np.testing.assert_array_equal(np.asarray(again.frames), np.asarray(demos.frames))
    with pytest.raises(AssertionError, match="rebuilt"):  # another resolution is another cache
        load_demos(tiny_root, TinyTaskSet(), image_size=40, progress=False)


def test_task_strings_map_to_task_ids_ignoring_case_and_whitespace(tiny_root):
    demos = load_demos(tiny_root, TinyTaskSet(), image_size=32, progress=False)
    want = np.concatenate([np.full(length, e % 2) for e, length in enumerate(LENGTHS)])
    np.testing.assert_array_equal(demos.task_id, want)
    assert demos.n_episodes == 3 and demos.data_resolution == 32
    assert set(demos.stats) == {"observation.state", "action"}
    assert demos.stats["action"]["max"][0] == pytest.approx(sum(LENGTHS) - 1)


def test_windows_clamp_history_and_pad_chunks_at_episode_ends(tiny_root):
    demos = load_demos(tiny_root, TinyTaskSet(), image_size=32, progress=False)
    sampler = WindowSampler(demos, n_obs_steps=2, chunk_size=16, batch_size=64, seed=3)
    batch = sampler.batch(5)
    rows = sampler.indices(5)
    assert batch["observation.images"].shape == (64, 2, 2, 3, 32, 32)
    assert batch["observation.state"].shape == (64, 2, 8)
    assert batch["action"].shape == (64, 16, 7) and batch["action_is_pad"].shape == (64, 16)
    for b, r in enumerate(rows):
        start, end = demos.episode_start[r], demos.episode_end[r]
        np.testing.assert_array_equal(batch["observation.state"][b, :, 0], [max(r - 1, start), r])
        valid = min(16, end - r)
        assert not batch["action_is_pad"][b, :valid].any() and batch["action_is_pad"][b, valid:].all()
        np.testing.assert_array_equal(batch["action"][b, :, 0], np.minimum(np.arange(r, r + 16), end - 1))
        assert batch["progress"][b] == pytest.approx((r - start) / (end - start - 1))
        assert batch["task_index"][b] == demos.task_id[r]
    np.testing.assert_array_equal(sampler.batch(5)["action"], batch["action"])  # a pure function of the step
    assert not np.array_equal(sampler.indices(6), rows)


def test_prefetcher_yields_the_samplers_batches_in_order(tiny_root):
    demos = load_demos(tiny_root, TinyTaskSet(), image_size=32, progress=False)
    sampler = WindowSampler(demos, 2, 8, 16, seed=0, frame_weight=np.linspace(1, 2, len(demos)))
    with Prefetcher(sampler, 3, 9) as batches:
        seen = [(step, batch) for step, batch in batches]
    assert [s for s, _ in seen] == list(range(3, 9))
    for step, batch in seen:
        np.testing.assert_array_equal(batch["observation.images"], sampler.batch(step)["observation.images"])
        assert batch["loss_weight"].shape == (16,)


def test_unmatched_task_strings_fail_naming_them(tmp_path):
    root = write_tiny_dataset(tmp_path / "other", lengths=(5, 5), tasks=["stack the cups", INSTRUCTIONS[1]])
    with pytest.raises(CapfloorError, match="'stack the cups'") as err:
        load_demos(root, TinyTaskSet(), image_size=32, progress=False)
    assert "\n" not in str(err.value)


def test_missing_dataset_is_a_one_line_error(tmp_path):
    with pytest.raises(CapfloorError, match="not found") as err:
        load_demos(tmp_path / "nowhere", TinyTaskSet(), image_size=32, progress=False)
    assert "\n" not in str(err.value)


def test_state_size_mismatch_is_an_error(tmp_path):
    root = write_tiny_dataset(tmp_path / "s9", lengths=(4,), state_dim=9)
    with pytest.raises(CapfloorError, match="9 dims"):
        load_demos(root, TinyTaskSet(), image_size=32, progress=False)


def test_libero_view_names_are_detected_and_view_maps_override():
    keys = ["observation.images.agentview_image", "observation.images.image2"]
    views = ("image", "wrist_image")
    assert resolve_views(keys, views) == {"image": keys[0], "wrist_image": keys[1]}
    swapped = resolve_views(keys, views, {"image2": "image", "agentview_image": "wrist_image"})
    assert swapped == {"image": keys[1], "wrist_image": keys[0]}
    with pytest.raises(CapfloorError, match="view map"):
        resolve_views(["observation.images.left", "observation.images.right"], views)
    with pytest.raises(CapfloorError, match="lacks"):
        resolve_views(keys, views, {"top": "image"})


def test_aliased_dataset_views_load(tmp_path):
    root = write_tiny_dataset(tmp_path / "lib", lengths=(6,), views=("image2", "agentview_image"))
    demos = load_demos(root, TinyTaskSet(), image_size=32, progress=False)
    assert demos.view_keys == {
        "image": "observation.images.agentview_image",
        "wrist_image": "observation.images.image2",
    }
    # view 0 of the dataset (image2, values v) is our wrist view; agentview holds 255 - v
    v = np.array([frame_value(0, f) for f in range(6)])
    assert np.abs(demos.frames[:, 1].reshape(6, -1).mean(1) - v).max() < 4
    assert np.abs(demos.frames[:, 0].reshape(6, -1).mean(1) - (255 - v)).max() < 4


def _place_in_hub_cache(root, cache, repo_id: str, commit: str, ref: str) -> None:
    """Lay ``root`` out as huggingface_hub's cache holds a downloaded dataset revision: content-named
    blobs, a snapshot directory of relative symlinks to them, and ``refs/<ref>`` naming the commit."""
    import hashlib
    import os

    repo = cache / f"datasets--{repo_id.replace('/', '--')}"
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        blob = repo / "blobs" / hashlib.sha256(path.read_bytes()).hexdigest()
        blob.parent.mkdir(parents=True, exist_ok=True)
        blob.write_bytes(path.read_bytes())
        link = repo / "snapshots" / commit / path.relative_to(root)
        link.parent.mkdir(parents=True, exist_ok=True)
        link.symlink_to(os.path.relpath(blob, link.parent))
    (repo / "refs").mkdir(parents=True, exist_ok=True)
    (repo / "refs" / ref).write_text(commit)


_RESOLVE = """
import json, sys
from capfloor.common.dataset_root import resolve_dataset_root
out = {"root": str(resolve_dataset_root("lerobot/libero"))}
if sys.argv[1:] == ["describe"]:  # what `capfloor tasks` shows for a task set with these demos
    from capfloor.catalog import describe
    info = describe("_tasksets:tiny_from_hub")
    out.update(present=info.data_present, note=getattr(info, "data_note", None))
print(json.dumps(out))
"""


def _resolve_in(env_changes: dict[str, str], *args: str) -> dict:
    """Resolve ``lerobot/libero`` in a fresh process: huggingface_hub and lerobot read their cache
    variables at import."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    here = Path(__file__).resolve().parent
    env = {k: v for k, v in os.environ.items() if k not in ("HF_HOME", "HF_HUB_CACHE", "HF_LEROBOT_HOME")}
    env.update(env_changes, PYTHONPATH=os.pathsep.join([str(here.parent.parent), str(here)]))
    proc = subprocess.run(
        [sys.executable, "-c", _RESOLVE, *args], capture_output=True, text=True, env=env, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_a_repo_id_resolves_through_the_hub_caches_own_lookup(tiny_root, tmp_path):
    from huggingface_hub import scan_cache_dir

    main_commit, branch_commit = "a" * 40, "b" * 40
    hub = tmp_path / "hf" / "hub"
    _place_in_hub_cache(tiny_root, hub, "lerobot/libero", main_commit, "main")
    # A newer download of another revision (`--revision v2`) sits beside it; main is still main's.
    other = write_tiny_dataset(tmp_path / "other", lengths=(5, 6))
    _place_in_hub_cache(other, hub, "lerobot/libero", branch_commit, "v2")
    repo = next(iter(scan_cache_dir(hub).repos))  # the layout is huggingface_hub's own
    assert (repo.repo_id, repo.repo_type, len(repo.revisions)) == ("lerobot/libero", "dataset", 2)

    found = _resolve_in({"HF_HOME": str(tmp_path / "hf")}, "describe")
    assert found["root"] == str(hub / "datasets--lerobot--libero" / "snapshots" / main_commit)
    assert found["present"] and found["note"].startswith(f"present: {len(LENGTHS)} episodes, in ")

    # $HF_HUB_CACHE is honoured on its own, and lerobot's own cache ($HF_LEROBOT_HOME) comes first.
    assert _resolve_in({"HF_HUB_CACHE": str(hub), "HF_HOME": str(tmp_path / "elsewhere")})["root"] == (
        str(hub / "datasets--lerobot--libero" / "snapshots" / main_commit)
    )
    lerobot_home = tmp_path / "lerobot"
    (lerobot_home / "lerobot").mkdir(parents=True)
    (lerobot_home / "lerobot" / "libero").symlink_to(other)
    found = _resolve_in({"HF_HUB_CACHE": str(hub), "HF_LEROBOT_HOME": str(lerobot_home)})
    assert found["root"] == str(lerobot_home / "lerobot" / "libero")
