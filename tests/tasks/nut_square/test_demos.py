from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from ups.tasks.nut_square.demos import generate_demos, load_demos
from ups.tasks.nut_square.layout import OBS_DIM, OBS_LAYOUT
from ups.tasks.nut_square.outcomes import first_grasp_boundary, place_outcome


def _contents(path: Path) -> dict[str, object]:
    """Every dataset and attribute of a file, for comparing two files."""
    out: dict[str, object] = {}

    def visit(name: str, item: object) -> None:
        if isinstance(item, h5py.Dataset):
            out[name] = np.asarray(item)
        for key, value in item.attrs.items():  # type: ignore[attr-defined]
            out[f"{name}@{key}"] = value

    with h5py.File(path, "r") as file:
        for key, value in file["data"].attrs.items():
            out[f"data@{key}"] = value
        file.visititems(visit)
    return out


@pytest.fixture(scope="module")
def three_demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return generate_demos(tmp_path_factory.mktemp("demos") / "full.hdf5", 3, progress=False)


def test_file_has_the_robomimic_layout(three_demos: Path) -> None:
    with h5py.File(three_demos, "r") as file:
        data = file["data"]
        assert sorted(data) == ["demo_0", "demo_1", "demo_2"]
        env_args = json.loads(data.attrs["env_args"])
        assert env_args["env_name"] == "NutAssemblySquare" and env_args["type"] == 1
        assert env_args["env_kwargs"]["control_freq"] == 20
        total = 0
        for index, name in enumerate(sorted(data)):
            demo = data[name]
            steps = int(demo.attrs["num_samples"])
            total += steps
            assert demo["actions"].shape == (steps, 7)
            assert demo["states"].shape == (steps, 45)
            assert demo["dones"][-1] == 1 and demo["dones"][:-1].sum() == 0
            for key, size in OBS_LAYOUT:
                assert demo["obs"][key].shape == (steps, size)
            assert demo.attrs["mode"] == ("left" if index % 2 == 0 else "right")
            assert "<mujoco" in demo.attrs["model_file"]
        assert data.attrs["total"] == total
        assert [n.decode() for n in file["mask/left"]] == ["demo_0", "demo_2"]
        assert [n.decode() for n in file["mask/right"]] == ["demo_1"]


def test_loaded_demos_end_in_their_mode(three_demos: Path) -> None:
    demos = load_demos(three_demos)
    assert [d.mode for d in demos] == ["left", "right", "left"]
    for demo in demos:
        assert demo.obs.shape == (len(demo), OBS_DIM)
        assert place_outcome(demo.obs[-1]) == demo.mode
        assert demo.grasp_end == first_grasp_boundary(demo.obs)
        assert demo.grasp_end is not None and 0 < demo.grasp_end < len(demo)


def test_resuming_gives_the_same_file_as_one_run(three_demos: Path, tmp_path: Path) -> None:
    resumed = tmp_path / "resumed.hdf5"
    generate_demos(resumed, 2, progress=False)
    # A crash in the middle of writing demo_2: a group without its completion attribute.
    with h5py.File(resumed, "a") as file:
        file["data"].create_group("demo_2").create_dataset("actions", data=np.zeros((4, 7)))
    assert [d.name for d in load_demos(resumed)] == ["demo_0", "demo_1"]
    generate_demos(resumed, 3, progress=False)
    expected, got = _contents(three_demos), _contents(resumed)
    assert expected.keys() == got.keys()
    for key, value in expected.items():
        np.testing.assert_array_equal(got[key], value, err_msg=key)
    # Asking for fewer demos than the file holds changes nothing.
    generate_demos(resumed, 1, progress=False)
    assert len(load_demos(resumed)) == 3


def test_other_settings_do_not_mix_into_a_file(three_demos: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy.hdf5"
    shutil.copy(three_demos, copy)
    with pytest.raises(ValueError, match="seed"):
        generate_demos(copy, 4, seed=1, progress=False)
    with pytest.raises(FileNotFoundError):
        load_demos(tmp_path / "missing.hdf5")


def test_robomimic_style_file_loads_the_same(three_demos: Path, tmp_path: Path) -> None:
    """A file with robosuite's own observation keys and no ups attributes: vectors, modes and
    grasp boundaries are recomputed from the simulator states."""
    foreign = tmp_path / "robomimic.hdf5"
    shutil.copy(three_demos, foreign)
    with h5py.File(foreign, "a") as file:
        for name in file["data"]:
            demo = file["data"][name]
            del demo["obs"]
            demo.create_dataset("obs/robot0_eef_pos", data=np.zeros((len(demo["actions"]), 3)))
            del demo.attrs["mode"], demo.attrs["grasp_end"]
    ours, theirs = load_demos(three_demos), load_demos(foreign)
    for a, b in zip(ours, theirs, strict=True):
        np.testing.assert_allclose(b.obs, a.obs, atol=1e-9)
        np.testing.assert_array_equal(b.actions, a.actions)
        assert (b.mode, b.grasp_end) == (a.mode, a.grasp_end)


def test_camera_demos_store_frames_of_the_same_episode(tmp_path: Path) -> None:
    path = generate_demos(tmp_path / "cams.hdf5", 1, cameras=True, progress=False)
    (demo,) = load_demos(path, images=True)
    assert set(demo.images) == {"agentview_image", "robot0_eye_in_hand_image"}
    for frames in demo.images.values():
        assert frames.shape == (len(demo), 84, 84, 3) and frames.dtype == np.uint8
    # Same episode as without cameras: rendering does not disturb the simulation.
    with h5py.File(path, "r") as file:
        assert json.loads(file["data"].attrs["env_args"])["env_kwargs"]["camera_heights"] == 84
    (plain,) = load_demos(generate_demos(tmp_path / "plain.hdf5", 1, progress=False))
    np.testing.assert_array_equal(demo.actions, plain.actions)
    assert load_demos(path)[0].images == {}


def test_noisy_demos_label_the_experts_clean_action(tmp_path: Path) -> None:
    """DART: the executed actions are perturbed, the labels are what the expert chose for the
    state it was in. Checked by replaying the executed actions from the demo's reset seed and
    asking a fresh noise-free expert along the way."""
    from ups.policies.dataset import load_trajectories
    from ups.tasks.nut_square.env import NutSquareEnv
    from ups.tasks.nut_square.expert import ScriptedExpert

    path = generate_demos(tmp_path / "dart.hdf5", 1, action_noise=0.1, progress=False)
    (demo,) = load_demos(path)
    assert demo.executed_actions is not None and demo.mode == "left"
    difference = demo.executed_actions - demo.actions
    assert 0.05 < float(np.abs(difference[:, :6]).mean()) < 0.1  # about 0.1 * sqrt(2 / pi)
    with h5py.File(path, "r") as file:
        reset_seed = int(file["data/demo_0"].attrs["seed"])
    env = NutSquareEnv()
    observation, _ = env.reset(seed=reset_seed)
    clean = ScriptedExpert("left")
    for t, executed in enumerate(demo.executed_actions):
        np.testing.assert_array_equal(observation.low_dim, demo.obs[t])
        np.testing.assert_array_equal(clean.act(observation), demo.actions[t])
        observation, *_ = env.step(executed)
    assert place_outcome(observation.low_dim) == "left"
    # Dynamics models read what was executed; policies the labels.
    (executed,) = load_trajectories(path, OBS_LAYOUT, executed_actions=True)
    (labels,) = load_trajectories(path, OBS_LAYOUT)
    np.testing.assert_array_equal(executed.actions, demo.executed_actions.astype(np.float32))
    np.testing.assert_array_equal(labels.actions, demo.actions.astype(np.float32))
    # a noise-free file has no executed_actions: both readings agree
    plain = generate_demos(tmp_path / "plain.hdf5", 1, action_noise=0.0, progress=False)
    assert load_demos(plain)[0].executed_actions is None
    np.testing.assert_array_equal(
        load_trajectories(plain, OBS_LAYOUT, executed_actions=True)[0].actions,
        load_trajectories(plain, OBS_LAYOUT)[0].actions,
    )
    env.close()
