"""Scripted demonstrations in the robomimic HDF5 layout, and a loader for them and robomimic's.

File layout (robomimic's, so a real robomimic ``square`` dataset loads the same way)::

    data                     attrs: env_args (JSON), total (sum of num_samples),
                                    ups_demo_config (JSON: seed, action_noise, cameras, layout)
    data/demo_N/actions      (T, 7)  float64  the expert's actions (the policy's labels)
    data/demo_N/executed_actions (T, 7) float64  only with action noise: the perturbed actions
                                     actually executed (replay these, and train dynamics on them)
    data/demo_N/states       (T, 45) float64  robosuite [time, qpos, qvel] before each action
    data/demo_N/rewards      (T,)    1.0 where the nut is placed and released
    data/demo_N/dones        (T,)    1 at the last step
    data/demo_N/obs/<field>  (T, size) one dataset per field of OBS_LAYOUT (observation before
                                     each action); with cameras also <camera>_image (T,84,84,3)
                             attrs: num_samples, model_file (MJCF XML), mode ("left"/"right"),
                                    grasp_end (index of the first place-phase step),
                                    seed (the reset seed), attempt
    mask/left, mask/right    robomimic filter keys: names of the demos of each mode

With ``action_noise`` the demos are DART-style (Laskey et al., 2017): every step executes the
expert's action plus Gaussian noise, so the demos wander into the states a learned policy drifts
into, but ``actions`` records the expert's noise-free action for the state it was in — the
correction a policy should learn there. Recording the executed noisy action instead would teach
the noise.

Demo ``i`` depends only on ``(seed, i)``: its mode is ``left`` for even ``i`` and ``right`` for
odd ``i``, its reset seed and noise come from ``numpy.random.default_rng([seed, i, attempt])``,
and a failed expert episode (rare) is retried with the next ``attempt``. That is what makes
generation resumable: a rerun keeps the complete demos already in the file (a demo is complete
once its ``num_samples`` attribute is written, the last thing written), drops a partial one, and
continues, producing the same file as an uninterrupted run.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ups.tasks.nut_square.expert import ScriptedExpert
from ups.tasks.nut_square.layout import OBS_DIM, OBS_LAYOUT
from ups.tasks.nut_square.outcomes import MODES, Mode, first_grasp_boundary, place_outcome

MAX_ATTEMPTS = 5
DEMO_MAX_STEPS = 400
DART_ACTION_NOISE = 0.1
"""Action noise of the default (shipped) demos. Measured with the shipped policy recipe over
100 evaluation episodes: clean demos 78% success, noise 0.1 94-96% (two training seeds), 0.15
83%; at 0.2 the expert rarely settles over the peg before the 400-step limit."""


@dataclass(frozen=True)
class Demo:
    """One demonstration, as the policy and world-model trainers consume it."""

    name: str
    obs: npt.NDArray[np.float64]
    """Observation vectors ``(T, D)`` (layout :data:`~.layout.OBS_LAYOUT`), before each action."""
    actions: npt.NDArray[np.float64]
    """The expert's actions ``(T, 7)`` (the labels a policy learns)."""
    states: npt.NDArray[np.float64]
    """robosuite flattened states ``(T, 45)``, before each action."""
    mode: Mode | None
    """Behaviour mode the demo ends in (None if it ends in neither)."""
    grasp_end: int | None
    """Index of the first step of the place phase (None if the nut is never lifted)."""
    images: Mapping[str, npt.NDArray[np.uint8]] = field(default_factory=dict, hash=False)
    """Camera frames ``(T, H, W, 3)`` uint8 by observation key, when loaded and present."""
    executed_actions: npt.NDArray[np.float64] | None = None
    """The actions actually executed ``(T, 7)`` when they differ from ``actions`` (DART demos
    made with action noise); None when ``actions`` were executed as they are."""

    def __len__(self) -> int:
        return len(self.actions)


def _demo_rng(seed: int, index: int, attempt: int) -> np.random.Generator:
    return np.random.default_rng([seed, index, attempt])


def demo_mode(index: int) -> Mode:
    return MODES[index % 2]


@dataclass(frozen=True)
class _Episode:
    actions: npt.NDArray[np.float64]
    executed_actions: npt.NDArray[np.float64]
    states: npt.NDArray[np.float64]
    obs: npt.NDArray[np.float64]
    images: dict[str, npt.NDArray[np.uint8]]
    rewards: npt.NDArray[np.float64]
    reset_seed: int


def _run_expert(env: Any, mode: Mode, rng: np.random.Generator, action_noise: float) -> _Episode:
    """One expert episode; raises RuntimeError when it does not end in ``mode``."""
    reset_seed = int(rng.integers(2**31 - 1))
    observation, _ = env.reset(seed=reset_seed)
    expert = ScriptedExpert(mode, action_noise=action_noise, rng=rng)
    actions, executed, states, obs, rewards = [], [], [], [], []
    images: dict[str, list[npt.NDArray[np.uint8]]] = {key: [] for key in observation.images}
    outcome = "failure"
    for _ in range(DEMO_MAX_STEPS):
        action = expert.act(observation)
        states.append(env.flat_state())
        obs.append(observation.low_dim)
        for key, frame in observation.images.items():
            images[key].append(frame)
        actions.append(expert.clean_action)
        executed.append(action)
        observation, reward, _, _, info = env.step(action)
        rewards.append(reward)
        outcome = info["outcome"]
        if expert.phase == "done" and outcome == mode:
            return _Episode(
                actions=np.array(actions),
                executed_actions=np.array(executed),
                states=np.array(states),
                obs=np.array(obs),
                images={key: np.array(frames) for key, frames in images.items()},
                rewards=np.array(rewards),
                reset_seed=reset_seed,
            )
    raise RuntimeError(f"expert episode ended with outcome {outcome!r}, wanted {mode!r}")


def _env_args(cameras: bool) -> dict[str, Any]:
    import robosuite

    from ups.tasks.nut_square.env import CAMERAS, ENV_NAME, IMAGE_SIZE, robosuite_kwargs

    kwargs = robosuite_kwargs()
    if cameras:
        kwargs.update(
            camera_names=list(CAMERAS), camera_heights=IMAGE_SIZE, camera_widths=IMAGE_SIZE
        )
    # robomimic's EnvType.ROBOSUITE_TYPE is 1.
    return {
        "env_name": ENV_NAME,
        "type": 1,
        "env_kwargs": kwargs,
        "env_version": robosuite.__version__,
    }


def _demo_config(seed: int, action_noise: float, cameras: bool) -> str:
    config: dict[str, Any] = {
        "seed": seed,
        "action_noise": action_noise,
        "cameras": cameras,
        "layout": OBS_LAYOUT,
    }
    if action_noise > 0:
        # Files of an earlier version recorded the noisy actions as labels; never mix the two.
        config["labels"] = "clean expert actions, noisy actions executed"
    return json.dumps(config, sort_keys=True)


def _demo_name(index: int) -> str:
    return f"demo_{index}"


def _complete_demos(data: Any) -> int:
    """Number of leading complete demos; deletes partial or out-of-order groups after them."""
    count = 0
    while _demo_name(count) in data and "num_samples" in data[_demo_name(count)].attrs:
        count += 1
    for name in list(data.keys()):
        if name.startswith("demo_") and int(name.split("_")[1]) >= count:
            del data[name]
    return count


def _write_demo(
    data: Any, index: int, episode: _Episode, mode: Mode, attempt: int, model_xml: str
) -> None:
    group = data.create_group(_demo_name(index))
    group.create_dataset("actions", data=episode.actions)
    if not np.array_equal(episode.executed_actions, episode.actions):
        group.create_dataset("executed_actions", data=episode.executed_actions)
    group.create_dataset("states", data=episode.states)
    group.create_dataset("rewards", data=episode.rewards)
    dones = np.zeros(len(episode.actions), dtype=np.int64)
    dones[-1] = 1
    group.create_dataset("dones", data=dones)
    obs_group = group.create_group("obs")
    start = 0
    for key, size in OBS_LAYOUT:
        obs_group.create_dataset(key, data=episode.obs[:, start : start + size])
        start += size
    for key, frames in episode.images.items():
        obs_group.create_dataset(key, data=frames, compression="gzip", compression_opts=4)
    boundary = first_grasp_boundary(episode.obs)
    group.attrs["model_file"] = model_xml
    group.attrs["mode"] = mode
    group.attrs["grasp_end"] = -1 if boundary is None else boundary
    group.attrs["seed"] = episode.reset_seed
    group.attrs["attempt"] = attempt
    # Written last: its presence marks the demo complete.
    group.attrs["num_samples"] = len(episode.actions)


def _write_masks(file: Any, count: int) -> None:
    if "mask" in file:
        del file["mask"]
    masks = file.create_group("mask")
    for mode in MODES:
        names = [_demo_name(i) for i in range(count) if demo_mode(i) == mode]
        masks.create_dataset(mode, data=np.array(names, dtype="S"))


@contextmanager
def _progress(total: int, done: int, enabled: bool) -> Iterator[tuple[Any, Any]]:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    with Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        disable=not enabled,
    ) as progress:
        task = progress.add_task("nut-square demos", total=total, completed=done)
        yield progress, task


def generate_demos(
    path: Path,
    n_demos: int = 120,
    seed: int = 0,
    action_noise: float = DART_ACTION_NOISE,
    cameras: bool = False,
    progress: bool = True,
) -> Path:
    """Generate ``n_demos`` scripted demonstrations (half per mode) into ``path``, resuming.

    An existing file made with the same ``seed``, ``action_noise`` and ``cameras`` is extended to
    ``n_demos`` (demos beyond ``n_demos`` are kept); one made with other settings is refused.
    """
    import h5py

    from ups.tasks.nut_square.env import NutSquareEnv

    if n_demos < 0:
        raise ValueError(f"n_demos must be non-negative, got {n_demos}")
    if action_noise < 0:
        raise ValueError(f"action_noise is a standard deviation, got {action_noise}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    config = _demo_config(seed, action_noise, cameras)
    with h5py.File(path, "a") as file:
        data = file.require_group("data")
        existing = data.attrs.get("ups_demo_config")
        if existing is not None and existing != config:
            raise ValueError(
                f"{path} holds demos made with {existing}, not {config}: use another path or "
                "the same seed/action_noise/cameras to extend it"
            )
        data.attrs["ups_demo_config"] = config
        data.attrs["env_args"] = json.dumps(_env_args(cameras))
        done = _complete_demos(data)
        if done < n_demos:
            env = NutSquareEnv(cameras=cameras, max_steps=DEMO_MAX_STEPS)
            model_xml = env.robosuite_env.sim.model.get_xml()
            with _progress(n_demos, done, progress) as (bar, task):
                for index in range(done, n_demos):
                    mode = demo_mode(index)
                    episode, attempt = _first_success(env, mode, seed, index, action_noise)
                    _write_demo(data, index, episode, mode, attempt, model_xml)
                    count = index + 1
                    data.attrs["total"] = sum(
                        int(data[_demo_name(i)].attrs["num_samples"]) for i in range(count)
                    )
                    _write_masks(file, count)
                    file.flush()
                    bar.advance(task)
            env.close()
        count = _complete_demos(data)
        data.attrs["total"] = sum(
            int(data[_demo_name(i)].attrs["num_samples"]) for i in range(count)
        )
        _write_masks(file, count)
    return path


def _first_success(
    env: Any, mode: Mode, seed: int, index: int, action_noise: float
) -> tuple[_Episode, int]:
    errors = []
    for attempt in range(MAX_ATTEMPTS):
        try:
            return _run_expert(env, mode, _demo_rng(seed, index, attempt), action_noise), attempt
        except RuntimeError as error:
            errors.append(str(error))
    raise RuntimeError(
        f"the scripted expert failed {MAX_ATTEMPTS} times on demo {index} ({mode}): {errors}; "
        "lower action_noise"
    )


def _demo_index(name: str) -> int:
    return int(name.split("_")[1])


def load_demos(path: Path, images: bool = False) -> list[Demo]:
    """Load every demo of a robomimic-layout file: ours, or a robomimic ``square`` dataset.

    Observation vectors come from the ``obs/<field>`` datasets when all fields of the layout are
    present; otherwise (a robomimic file) they are computed from ``states`` in the simulator, so
    the vector means the same thing whatever made the file. Mode and grasp boundary come from
    the demo's attributes, or are classified from its observations.
    """
    import h5py

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no demonstration file at {path}")
    demos = []
    converter: Any = None
    with h5py.File(path, "r") as file:
        if "data" not in file:
            raise ValueError(f"{path} is not a robomimic-layout file: it has no 'data' group")
        data = file["data"]
        names = sorted((n for n in data if n.startswith("demo_")), key=_demo_index)
        for name in names:
            group = data[name]
            if "num_samples" not in group.attrs:
                continue  # an interrupted write; generate_demos will redo it
            states = np.asarray(group["states"])
            obs_group = group.get("obs", {})
            if all(key in obs_group for key, _ in OBS_LAYOUT):
                obs = np.concatenate([np.asarray(obs_group[key]) for key, _ in OBS_LAYOUT], -1)
            else:
                if converter is None:
                    converter = _StateObserver()
                obs = converter.observe(states)
            if obs.shape[1] != OBS_DIM:
                raise ValueError(f"{path}:{name} has observations of width {obs.shape[1]}")
            mode = group.attrs.get("mode")
            if mode is None:
                outcome = place_outcome(obs[-1], require_release=False)
                mode = None if outcome == "failure" else outcome
            grasp_end = group.attrs.get("grasp_end")
            if grasp_end is None:
                grasp_end = first_grasp_boundary(obs)
            elif int(grasp_end) < 0:
                grasp_end = None
            frames = {}
            if images:
                frames = {k: np.asarray(v) for k, v in obs_group.items() if k.endswith("_image")}
            demos.append(
                Demo(
                    name=name,
                    obs=obs,
                    actions=np.asarray(group["actions"]),
                    states=states,
                    mode=None if mode is None else str(mode),  # type: ignore[arg-type]
                    grasp_end=None if grasp_end is None else int(grasp_end),
                    images=frames,
                    executed_actions=(
                        np.asarray(group["executed_actions"])
                        if "executed_actions" in group
                        else None
                    ),
                )
            )
    if converter is not None:
        converter.close()
    return demos


class _StateObserver:
    """Computes observation vectors from robosuite flattened states (for robomimic files)."""

    def __init__(self) -> None:
        from ups.tasks.nut_square.env import NutSquareEnv

        self._env = NutSquareEnv()

    def observe(self, states: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        return np.array([self._env.observe_flat_state(row) for row in states])

    def close(self) -> None:
        self._env.close()
