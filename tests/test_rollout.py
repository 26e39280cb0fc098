"""Batched multi-attempt rollouts and the improve loop, on real Meta-World (small)."""

import dataclasses
import json
import shutil
import signal
import subprocess
import sys
import time
from functools import partial
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("metaworld")

from sime import ExplorationSampler  # noqa: E402
from sime.config import ImproveConfig  # noqa: E402
from sime.diffusion.train import load_policy, trained_steps  # noqa: E402
from sime.envs import make_env  # noqa: E402
from sime.envs.demos import task_from_env_args  # noqa: E402
from sime.loop import ImproveRun, run_improve  # noqa: E402
from sime.metrics import success_summary  # noqa: E402
from sime.report import comparison_table, write_report  # noqa: E402
from sime.rollout import Exploration, collect, exploring  # noqa: E402
from sime.storage import EpisodeStore, read_env_args, read_hdf5  # noqa: E402
from sime.wrappers import NonRepeatableResetError  # noqa: E402

ENV = partial(make_env, "reach-v3", max_episode_steps=24)


@pytest.fixture(scope="module")
def policy(reach_policy):
    return reach_policy


def test_collect_tags_attempts_and_resumes(policy, tmp_path):
    store = EpisodeStore(tmp_path / "eps.hdf5")
    episodes = collect(
        policy,
        ENV,
        num_states=3,
        attempts=2,
        seed=5,
        store=store,
        num_envs=2,
        progress=False,
        exploration=Exploration("modal", noise_scale=0.5),
        metadata={"round": 0},
    )
    assert [(e.initial_state_id, e.attempt) for e in episodes] == [(s, a) for s in range(3) for a in range(2)]
    assert all(len(e) == 24 and e.actions.shape == (24, 4) for e in episodes)
    assert episodes[0].metadata["exploration"] == {
        "kind": "modal",
        "noise_scale": 0.5,
        "noise_units": "raw",
        "schedule": "annealed",
    }
    # attempts of one state start identically; different states do not
    first = [e.observations["obs"][0] for e in episodes]
    assert np.array_equal(first[0], first[1]) and not np.array_equal(first[0], first[2])
    again = collect(policy, ENV, num_states=3, attempts=2, seed=5, store=EpisodeStore(tmp_path / "eps.hdf5"), progress=False)
    assert [np.array_equal(a.actions, b.actions) for a, b in zip(episodes, again)] == [True] * 6
    assert len(read_hdf5(EpisodeStore(tmp_path / "eps.hdf5").consolidate())) == 6


class _InterruptedStore(EpisodeStore):
    """A real store that raises KeyboardInterrupt once it holds ``limit`` new episodes, as Ctrl-C would."""

    def __init__(self, path, limit):
        super().__init__(path)
        self.limit = limit

    def append(self, episode):
        super().append(episode)
        self.limit -= 1
        if self.limit == 0:
            raise KeyboardInterrupt


@pytest.mark.parametrize(
    "exploration", [Exploration("modal", noise_scale=0.5, noise_units="normalized"), Exploration("ddim", eta=1.0)]
)
def test_killed_and_resumed_collection_equals_an_uninterrupted_one(policy, tmp_path, exploration):
    run = partial(collect, policy, ENV, 5, 2, exploration, 3, num_envs=2, progress=False)
    whole = run(EpisodeStore(tmp_path / "whole.hdf5"))
    with pytest.raises(KeyboardInterrupt):
        run(_InterruptedStore(tmp_path / "cut.hdf5", limit=3))
    assert len(EpisodeStore(tmp_path / "cut.hdf5").keys()) == 3
    resumed = run(EpisodeStore(tmp_path / "cut.hdf5"))
    assert [e.key for e in resumed] == [e.key for e in whole]
    for a, b in zip(whole, resumed):
        assert np.array_equal(a.actions, b.actions) and np.array_equal(a.observations["obs"], b.observations["obs"])
    assert len({e.actions.tobytes() for e in whole}) == len(whole)  # the noise differs between attempts


def test_early_stopped_states_resume_without_replaying(policy, tmp_path):
    run = partial(
        collect,
        policy,
        ENV,
        3,
        3,
        Exploration("ddim"),
        4,
        num_envs=2,
        progress=False,
        stop_state=lambda wins, played: played == 2,
    )
    whole = run(EpisodeStore(tmp_path / "eps.hdf5"))
    assert [e.key for e in whole] == [(s, a) for s in range(3) for a in range(2)]
    store, timing = EpisodeStore(tmp_path / "eps.hdf5"), {}
    again = run(store, timing=timing)
    assert [e.actions.tobytes() for e in again] == [e.actions.tobytes() for e in whole] and len(store) == 6
    assert timing == {}  # nothing was rolled out again


def test_attempts_spread_over_workers_equal_attempts_played_in_turn(policy):
    """Four workers share each state's attempts; one worker plays them in turn: same episodes."""
    stop = lambda wins, played: played == 2 and wins == 0  # noqa: E731
    run = partial(collect, policy, ENV, 3, 3, Exploration("ddim"), 4, progress=False, stop_state=stop)
    timing = {}
    spread, in_turn = run(num_envs=4, timing=timing), run(num_envs=1, asynchronous=False)
    assert [e.key for e in spread] == [e.key for e in in_turn]
    for a, b in zip(spread, in_turn):
        assert np.array_equal(a.observations["obs"][0], b.observations["obs"][0])
        np.testing.assert_allclose(a.actions, b.actions, atol=1e-5)  # batch rows round alike to ~1e-6
    assert 0 <= timing["idle_row_share"] < 1


def _reach_with_an_unseeded_hand():
    """reach-v3 whose hand starts where a draw at construction puts it, as an unseeded
    robosuite build drew Lift's cube: each instance repeats its own states, not another's."""
    env = ENV()
    mw = env.unwrapped._mw
    mw.hand_init_pos = mw.hand_init_pos + np.random.default_rng().uniform(-0.01, 0.01, 3)
    return env


def test_a_state_whose_attempts_start_apart_on_two_workers_is_refused(policy, tmp_path):
    with pytest.raises(NonRepeatableResetError, match=r"attempt 1 of initial state 0 \(reset seed \d+\)"):
        collect(policy, _reach_with_an_unseeded_hand, 2, 2, num_envs=2, asynchronous=False, progress=False)
    store = EpisodeStore(tmp_path / "eps.hdf5")
    collect(policy, ENV, 1, 2, store=store, num_envs=1, asynchronous=False, progress=False)
    with pytest.raises(NonRepeatableResetError):  # a resumed run meets the stored attempts' first observation
        collect(policy, _reach_with_an_unseeded_hand, 1, 3, store=store, num_envs=1, asynchronous=False, progress=False)


def test_early_stop_needs_inter_demo_selection():
    with pytest.raises(ValueError, match="early_stop needs selection 'inter_demo'"):
        ImproveConfig(early_stop=True, selection="random")


def test_vector_and_single_env_rollouts_see_the_same_initial_states(policy):
    single = collect(policy, ENV, 2, 1, seed=9, num_envs=1, asynchronous=False, progress=False)
    batched = collect(policy, ENV, 2, 1, seed=9, num_envs=2, progress=False)
    for a, b in zip(single, batched):
        assert np.array_equal(a.observations["obs"][0], b.observations["obs"][0])


def test_exploring_restores_the_denoiser(policy):
    model = policy.model
    with exploring(policy, Exploration("modal"), torch.Generator()) as kwargs:
        assert isinstance(policy.model, ExplorationSampler) and kwargs["eta"] == 0.0
    assert policy.model is model
    with exploring(policy, Exploration("ddim", eta=1.0), torch.Generator()) as kwargs:
        assert kwargs == {"eta": 1.0, "action_noise_std": 0.0}
    with pytest.raises(ValueError, match="'bogus'"):
        Exploration("bogus")


# The smallest loop on a real simulator: 2 demos, 2 x 2 collection, 2 evaluation states.
TINY_LOOP = dict(task="reach-v3", demos=2, collect_states=2, collect_attempts=2, eval_states=2, num_envs=2)
TINY_TRAIN = {"iterations": 20, "batch_size": 16}
TINY_MLP = {"denoiser": "mlp", "horizon": 8, "n_action_steps": 4}


def test_improve_runs_end_to_end_and_resumes(tmp_path, monkeypatch):
    cfg = ImproveConfig(
        **TINY_LOOP,
        eval_attempts=2,
        train=TINY_TRAIN,
        max_episode_steps=20,
        policy={"down_dims": [16, 32], "step_embed_dim": 16},
    )
    results = run_improve(cfg, tmp_path, progress=False)
    rounds = results["seeds"]["0"]["rounds"]
    assert set(rounds[1]) == {"baseline", "sime"} and rounds[0]["init"]["eval"]["episodes"] == 4
    assert [row["arm"] for row in results["summary"]["table"]] == ["init", "baseline", "sime"]
    table = write_report(tmp_path)
    assert "SIME" in table
    comparison = comparison_table([tmp_path, tmp_path]).splitlines()
    assert (
        len(comparison) == 3
        and "kind=modal" in comparison[1]
        and "inter_demo" in comparison[1]
        and (tmp_path / "diversity.png").exists()
        and (tmp_path / "trajectories.png").exists()
    )
    collected = read_hdf5(tmp_path / "seed0/round0/sime/collect.hdf5")
    assert {e.metadata["arm"] for e in collected} == {"sime"} and collected[0].metadata["exploration"]["kind"] == "modal"
    assert task_from_env_args(read_env_args(tmp_path / "seed0/round0/sime/collect.hdf5")) == "reach-v3"
    stamp = (tmp_path / "seed0/round1/sime/policy.pt").stat().st_mtime

    def no_workers(*args, **kwargs):
        raise AssertionError("resuming a finished run started simulator workers (~0.7 GB each)")

    monkeypatch.setattr("sime.loop.make_vector_env", no_workers)
    assert run_improve(cfg, tmp_path, progress=False)["summary"] == results["summary"]
    monkeypatch.undo()
    assert (tmp_path / "seed0/round1/sime/policy.pt").stat().st_mtime == stamp
    with pytest.raises(ValueError, match="another config"):
        run_improve(ImproveConfig(task="reach-v3", demos=3), tmp_path, progress=False)

    # An ablation runs the SIME arm only and reuses the demos and π0 of the run it compares against.
    ablation = tmp_path / "ablation"
    for name in ("demos.hdf5", "seed0/round0/init/policy.pt", "seed0/round0/init/eval.hdf5"):
        (ablation / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(tmp_path / name, ablation / name)
    pi0_stamp = (ablation / "seed0/round0/init/policy.pt").stat().st_mtime
    one_arm = dataclasses.replace(
        cfg, arms=("sime",), exploration=Exploration("modal", 0.1, "constant"), rounds=2, finetune=True, finetune_iterations=8
    )
    # Killed while training round 2's policy: results.json keeps the rounds already finished.
    train_policy = ImproveRun.policy

    def killed_in_round_2(run, seed, round_, *args):
        if round_ == 2:
            raise KeyboardInterrupt
        return train_policy(run, seed, round_, *args)

    monkeypatch.setattr(ImproveRun, "policy", killed_in_round_2)
    with pytest.raises(KeyboardInterrupt):
        run_improve(one_arm, ablation, progress=False)
    partial_run = json.loads((ablation / "results.json").read_text())
    assert "summary" not in partial_run and [list(r) for r in partial_run["seeds"]["0"]["rounds"]] == [["init"], ["sime"]]
    monkeypatch.undo()
    ablated = run_improve(one_arm, ablation, progress=False)
    assert [(row["round"], row["arm"]) for row in ablated["summary"]["table"]] == [(0, "init"), (1, "sime"), (2, "sime")]
    # Round 2 continues the arm: its own policy, new states, and all data selected so far.
    later = read_hdf5(ablation / "seed0/round1/sime/collect.hdf5")
    assert {e.metadata["round"] for e in later} == {1} and later[0].metadata["policy"] == "seed0/round1/sime/policy.pt"
    assert later[0].metadata["collection_seed"] == 1001
    entries = ablated["seeds"]["0"]["rounds"]
    assert entries[2]["sime"]["training_episodes"] == entries[1]["sime"]["training_episodes"] + entries[2]["sime"]["selected"]
    assert ablated["summary"]["table"][0] == results["summary"]["table"][0]
    assert (ablation / "seed0/round0/init/policy.pt").stat().st_mtime == pi0_stamp
    # Fine-tuned rounds train their own step count from the policy before them; π0 keeps its own.
    steps = [trained_steps(ablation / f"seed0/round{r}/{arm}/policy.pt") for r, arm in ((0, "init"), (1, "sime"), (2, "sime"))]
    assert steps == [TINY_TRAIN["iterations"], 8, 8]
    assert not (ablation / "seed0/round0/baseline").exists()
    # The retraining control: π0 fine-tuned the arms' steps on the demos alone, on π0's evaluation states.
    control = ImproveRun(one_arm, ablation, progress=False).demos_only(0)
    assert trained_steps(ablation / "seed0/round1/demos_only/policy.pt") == 8 and control["attempts"] == 2
    keys = [
        [e.key for e in read_hdf5(ablation / f"seed0/round{r}/{arm}/eval.hdf5")] for r, arm in ((0, "init"), (1, "demos_only"))
    ]
    assert keys[0] == keys[1] and len(control["per_state_successes"]) == TINY_LOOP["eval_states"]
    with pytest.raises(ValueError, match="needs finetune=True"):
        ImproveRun(cfg, tmp_path, progress=False).demos_only(0)
    # A fine-tune refits the normalizers on its data unless told to keep π0's.
    pi0 = ablation / "seed0/round0/init/policy.pt"
    data = read_hdf5(ablation / "demos.hdf5") + later
    maps = {}
    for keep in (False, True):
        run = ImproveRun(dataclasses.replace(one_arm, keep_normalizers=keep), tmp_path / f"keep{keep}", progress=False)
        maps[keep] = load_policy(run.policy(0, 1, "sime", data, pi0)).obs_normalizer.scale
    assert torch.equal(maps[True], load_policy(pi0).obs_normalizer.scale) and not torch.equal(maps[False], maps[True])
    # demo_share draws the demos at that share of each batch instead of per window, so the same data teaches otherwise.
    shared = ImproveRun(dataclasses.replace(one_arm, demo_share=0.5), tmp_path / "share", progress=False)
    alike = tmp_path / "keepFalse/seed0/round1/sime/policy.pt"
    tuned = shared.policy(0, 1, "sime", read_hdf5(ablation / "demos.hdf5"), pi0, later)
    assert not torch.equal(flat_weights(tuned), flat_weights(alike))
    # Training frees the idle rollout workers (a simulator and torch each); rollouts restart them.
    envs = run._workers()
    run.policy(0, 2, "sime", data, pi0)
    assert run._envs is None and envs.closed
    assert "SIME" in write_report(ablation) and "-" in comparison_table([ablation]).splitlines()[1]


def test_retrain_offset_changes_only_the_retrained_policies_training_seed(tmp_path):
    def weights(offset, seed, round_):
        cfg = ImproveConfig(**TINY_LOOP, train=TINY_TRAIN, policy=TINY_MLP, retrain_offset=offset, seeds=(seed,))
        run = ImproveRun(cfg, tmp_path / f"offset{offset}_seed{seed}", progress=False)
        return flat_weights(run.policy(seed, round_, "sime", run.demos(), None))

    # Trained from scratch, π1 of seed 0 at offset 1 is π1 of training seed 1; π0 keeps seed 0.
    retrained = weights(1, 0, 1)
    assert torch.equal(retrained, weights(0, 1, 1)) and not torch.equal(retrained, weights(0, 0, 1))
    assert torch.equal(weights(1, 0, 0), weights(0, 0, 0))
    with pytest.raises(ValueError, match="retrain_offset must be a non-negative int, got -1"):
        ImproveConfig(retrain_offset=-1)


def flat_weights(path: Path) -> torch.Tensor:
    """Every weight of a saved policy in one vector, to compare two trainings."""
    return torch.cat([p.flatten() for p in load_policy(path).state_dict().values()])


def test_round_0_baseline_collection_reuses_pi0_in_sample_attempts(tmp_path):
    from sime.selection import cannot_be_selected

    cfg = ImproveConfig(
        **TINY_LOOP,
        eval_attempts=2,
        in_sample_eval=True,
        early_stop=True,
        arms=("baseline",),
        train=TINY_TRAIN,
        max_episode_steps=20,
        policy=TINY_MLP,
    )
    run_improve(cfg, tmp_path, progress=False)
    reused = read_hdf5(tmp_path / "seed0/round0/baseline/collect.hdf5")
    assert {(e.metadata["arm"], e.metadata["replayed_from"]) for e in reused} == {
        ("baseline", "seed0/round0/init/eval_in_sample.hdf5")
    }
    assert not any(e.metadata.get("evaluation") for e in reused)
    # what playing the collection gives: the same attempts, step for step
    env_fn = ImproveRun(cfg, tmp_path, progress=False).env_fn
    stop = cannot_be_selected(cfg.threshold, cfg.collect_attempts)
    pi0 = load_policy(tmp_path / "seed0/round0/init/policy.pt")
    played = collect(pi0, env_fn, 2, 2, Exploration(), 1000, num_envs=2, progress=False, stop_state=stop)
    assert [e.key for e in reused] == [e.key for e in played]
    assert [e.success for e in reused] == [e.success for e in played]
    for a, b in zip(reused, played):
        np.testing.assert_allclose(a.actions, b.actions, atol=1e-5)


@pytest.fixture
def one_torch_thread():
    """One thread in the driver gives each arm process one thread too, so both runs sum alike, bit for bit."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_arms_played_in_their_own_processes_give_the_one_process_run(tmp_path, one_torch_thread):
    cfg = ImproveConfig(
        **TINY_LOOP,
        eval_attempts=2,
        rounds=2,
        train=TINY_TRAIN,
        max_episode_steps=20,
        policy=TINY_MLP,
    )
    one = run_improve(cfg, tmp_path / "one", progress=False)
    apart = run_improve(cfg, tmp_path / "apart", progress=False, parallel_arms=True)
    assert apart == one and [list(r) for r in apart["seeds"]["0"]["rounds"]] == [["init"]] + [["baseline", "sime"]] * 2
    for arm in ("baseline", "sime"):
        a, b = (read_hdf5(tmp_path / run / f"seed0/round1/{arm}/collect.hdf5") for run in ("one", "apart"))
        assert [e.key for e in a] == [e.key for e in b]
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x.actions, y.actions)
    (tmp_path / "one/seed0/round2/sime/eval.hdf5").unlink()  # as if killed in the sime arm's last evaluation
    resumed = ImproveRun(cfg, tmp_path / "one", progress=False, parallel_arms=True)
    assert [resumed._arm_played(0, arm) for arm in ("baseline", "sime")] == [True, False]  # only sime is respawned
    assert resumed.run() == one
    with pytest.raises(ValueError, match="cannot be pickled"):
        ImproveRun(cfg, tmp_path / "one", env_fn=lambda: make_env("reach-v3"), progress=False, parallel_arms=True)
    with pytest.raises(ValueError, match="running cluster"):
        ImproveRun(cfg, tmp_path / "one", progress=False, backend="ray", parallel_arms=True)


def _stat(proc: Path) -> list[str]:
    """A process's /proc stat fields after its name: state, parent pid, ...; [] once it is gone."""
    try:
        return (proc / "stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return []


def _children(parent: int, spawned: bool = False) -> list[int]:
    """The child processes of ``parent`` (Linux /proc); ``spawned``: only those started by
    multiprocessing's spawn, which are a driver's arm processes once they started."""
    pids = []
    for proc in Path("/proc").glob("[0-9]*"):
        fields = _stat(proc)
        try:
            spawn = b"spawn_main" in (proc / "cmdline").read_bytes()
        except OSError:  # ended meanwhile
            continue
        if fields and int(fields[1]) == parent and (spawn or not spawned):
            pids.append(int(proc.name))
    return pids


def _alive(pid: int) -> bool:
    fields = _stat(Path("/proc") / str(pid))
    return bool(fields) and fields[0] != "Z"


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT], ids=["killed", "ctrl-c"])
def test_arm_processes_end_when_their_driver_is_killed(tmp_path, sig):
    """SIGKILL: each arm notices its driver is gone; SIGINT (Ctrl-C): the driver ends them."""
    # 400 collection attempts of 200 steps each: the arms are still collecting when the driver dies
    cfg = dict(TINY_LOOP, collect_states=200, eval_attempts=2, max_episode_steps=200)
    cfg.update(train=TINY_TRAIN, policy=TINY_MLP)
    (tmp_path / "config.json").write_text(json.dumps(ImproveConfig(**cfg).to_dict()))
    script = (
        # Ctrl-C as a terminal's driver gets it: a job a shell puts in the background (CI's, maybe)
        # starts with SIGINT ignored, and so would this driver
        "import signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
        "import sys; from sime.config import ImproveConfig; from sime.loop import run_improve; "
        "run_improve(ImproveConfig.from_file(sys.argv[1]), sys.argv[2], progress=False, parallel_arms=True)"
    )
    root = Path(__file__).parents[1]  # where `python -c` finds sime, installed or not
    stderr = tmp_path / "stderr.txt"
    with stderr.open("w") as err:
        argv = [sys.executable, "-c", script, str(tmp_path / "config.json"), str(tmp_path / "run")]
        driver = subprocess.Popen(argv, cwd=root, stderr=err)
    try:
        # π0 trains and is evaluated before the arms start: minutes when other jobs share the cores
        deadline = time.monotonic() + 600
        while len(arms := _children(driver.pid, spawned=True)) < 2 or not all(_children(arm) for arm in arms):
            assert driver.poll() is None and time.monotonic() < deadline, "the arms never started their env workers"
            time.sleep(0.2)
        time.sleep(3)
        workers = [w for arm in arms for w in _children(arm)]
        assert all(_alive(pid) for pid in arms + workers)  # playing their collections
        driver.send_signal(sig)
        assert driver.wait(timeout=60) != 0
    finally:
        driver.kill()
        driver.wait()
    deadline = time.monotonic() + 20
    while any(_alive(pid) for pid in arms + workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(_alive(pid) for pid in arms + workers)
    printed = stderr.read_text()
    assert "BrokenPipeError" not in printed, printed[-6000:]  # their env workers ended quietly with them


def test_early_stopped_cuts_each_state_where_a_collection_would():
    from sime.episodes import Episode
    from sime.rollout import early_stopped

    outcomes = {0: [1, 1, 0, 1], 1: [0, 0, 0, 0], 2: [1, 0, 1, 1]}  # state -> success per attempt
    episodes = [
        Episode({"obs": np.zeros((1, 1))}, np.zeros((1, 1)), success=bool(w), initial_state_id=s, attempt=a)
        for s, wins in outcomes.items()
        for a, w in enumerate(wins)
    ]
    kept = early_stopped(episodes, 4, lambda wins, played: wins == 2)
    assert [e.key for e in kept] == [(0, 0), (0, 1), *[(1, a) for a in range(4)], (2, 0), (2, 1), (2, 2)]


def test_improve_runs_on_camera_images_end_to_end(tmp_path):
    from sime.protocol import paper_config

    assert paper_config("reach-v3", {"cameras": ["corner"]}).exploration.noise_scale == 0.5  # the released image σ
    cfg = ImproveConfig(
        **TINY_LOOP,
        eval_attempts=1,
        arms=("sime",),
        exploration=Exploration("modal", noise_scale=0.5, noise_units="normalized"),
        train={"iterations": 10, "batch_size": 8},
        policy=dict(TINY_MLP, image_feature_dim=8),
        max_episode_steps=12,
        cameras=("corner",),
        image_size=32,
    )
    results = run_improve(cfg, tmp_path, progress=False)
    assert results["seeds"]["0"]["rounds"][1]["sime"]["eval"]["episodes"] == 2
    collected = read_hdf5(tmp_path / "seed0/round0/sime/collect.hdf5")
    frames = collected[0].observations["corner_image"]
    assert frames.dtype == np.uint8 and frames.shape == (len(collected[0]), 32, 32, 3) and frames.std() > 0
    pi1 = load_policy(tmp_path / "seed0/round1/sime/policy.pt")
    assert pi1.config.image_keys == ("corner_image",) and pi1.config.obs_keys == ("obs",)
    # `sime eval` remakes the envs with the cameras the checkpoint records.
    from sime.cli import main

    args = ["eval", str(tmp_path / "seed0/round1/sime/policy.pt"), "reach-v3", "--states", "1", "--attempts", "1"]
    assert main([*args, "--num-envs", "1", "--max-episode-steps", "5"]) == 0
    # `sime collect` records in its store the task and cameras the rollouts ran with
    args[0], store = "collect", tmp_path / "more.hdf5"
    assert main([*args, "--num-envs", "1", "--max-episode-steps", "5", "--noise-units", "normalized", "-o", str(store)]) == 0
    env_args = read_env_args(store)
    assert task_from_env_args(env_args) == "reach-v3" and env_args["env_kwargs"]["camera_names"] == ["corner"]
    assert read_env_args(tmp_path / "seed0/round0/sime/collect.hdf5") == env_args  # and so does the loop


@pytest.mark.parametrize(
    "bad,match",
    [
        ({"demos": 0}, "demos"),
        ({"selection": "best"}, "'best'"),
        ({"threshold": 2.0}, "threshold"),
        ({"policy": {"width": 3}}, "width"),
        ({"arms": ("sime", "oracle")}, "oracle"),
        ({"arms": ()}, "arms"),
        ({"demo_strategies": "random"}, "demo_strategies"),
        ({"cameras": ("corner",)}, "noise_units 'raw'"),
        ({"image_size": 4}, "image_size"),
    ],
)
def test_bad_config_fails_before_work(bad, match):
    with pytest.raises(ValueError, match=match):
        ImproveConfig(**bad)


def test_success_summary_counts_states():
    from sime import Episode

    eps = [
        Episode({"o": np.zeros((1, 1))}, np.zeros((1, 1)), success=s, initial_state_id=i // 2, attempt=i % 2)
        for i, s in enumerate([True, True, False, True, False, False])
    ]
    summary = success_summary(eps)
    assert summary["per_state_successes"] == [2, 1, 0] and summary["success_rate"] == pytest.approx(0.5)
    assert summary["all_success"] == pytest.approx(1 / 3) and summary["all_failure"] == pytest.approx(1 / 3)


def test_paper_protocol_runs_the_loop_with_the_mlp_and_evaluates_in_sample(tmp_path):
    from sime.protocol import paper_config

    small = {
        "demos": 3,
        "seeds": [0],
        "collect_states": 2,
        "collect_attempts": 2,
        "eval_states": 2,
        "eval_attempts": 1,
        "train": dict(TINY_TRAIN, warmup=5),
        "max_episode_steps": 25,
        "num_envs": 2,
        "policy": {"denoiser": "mlp", "mlp_width": 32, "mlp_depth": 1, "step_embed_dim": 16},
    }
    cfg = paper_config("reach-wall-v3", small)
    results = run_improve(cfg, tmp_path, progress=False)
    init = results["seeds"]["0"]["rounds"][0]["init"]["eval"]
    assert init["episodes"] == 2 and init["in_sample"]["episodes"] == 2 * 1
    collected = read_hdf5(tmp_path / "seed0/round0/sime/collect.hdf5")
    in_sample = read_hdf5(tmp_path / "seed0/round0/init/eval_in_sample.hdf5")
    first = {e.initial_state_id: e.observations["obs"][0] for e in collected}
    assert all(np.array_equal(e.observations["obs"][0], first[e.initial_state_id]) for e in in_sample)
    assert collected[0].metadata["exploration"] == {
        "kind": "modal",
        "noise_scale": 0.01,
        "noise_units": "raw",
        "schedule": "annealed",
    }
    assert {d.metadata["strategy"] for d in read_hdf5(tmp_path / "demos.hdf5")} == {"over", "left", "right"}


def test_result_table_shows_collection_and_selection_and_warns_when_nothing_was_selected():
    from sime.loop import summarize
    from sime.report import result_table

    def entry(rate, selected):
        return {"collected": {"success_rate": 0.2}, "selected": selected, "eval": {"success_rate": rate}}

    results = {
        "config": {"task": "t", "eval_states": 2, "eval_attempts": 5, "collect_states": 3, "collect_attempts": 5},
        "seeds": {
            "0": {"rounds": [{"init": {"eval": {"success_rate": 0.5}}}, {"baseline": entry(0.4, 0), "sime": entry(0.6, 4)}]}
        },
    }
    results["summary"] = summarize(results)
    table = result_table(results)
    assert "collected" in table and "selected" in table
    sime_line = next(line for line in table.splitlines() if "SIME" in line)
    assert sime_line.split()[-2:] == ["0.200", "4"] and "+20%" in sime_line
    assert "warning: baseline in round 1 selected no episode" in table and "SIME in round 1 selected" not in table


def test_progress_bars_name_the_stage_and_stay(policy, capfd):
    collect(policy, ENV, 1, 1, seed=2, num_envs=1, progress=True, desc="seed 0 round 1 SIME: eval")
    err = capfd.readouterr().err
    assert "seed 0 round 1 SIME: eval" in err and "100%" in err.split("\r")[-1]  # the finished bar is left standing
