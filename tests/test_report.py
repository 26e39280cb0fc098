"""The run's plots say what happened: no hidden lines or clipped markers, no spread claimed for one seed."""

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402

from sime import Episode  # noqa: E402
from sime.loop import summarize  # noqa: E402
from sime.report import success_by_round_figure, trajectory_figure  # noqa: E402
from sime.storage import write_hdf5  # noqa: E402


def _results(seeds):
    def arm(rate):
        return {"collected": {"success_rate": 0.2}, "selected": 1, "training_episodes": 3, "eval": {"success_rate": rate}}

    results = {
        "config": {"task": "t", "arms": ["baseline", "sime"]},
        "seeds": {
            str(s): {"rounds": [{"init": {"eval": {"success_rate": 0.0}}}, {"baseline": arm(0.0), "sime": arm(0.0)}]}
            for s in range(seeds)
        },
    }
    results["summary"] = summarize(results)
    return results


def test_success_by_round_shows_both_arms_and_no_spread_for_one_seed():
    ax = success_by_round_figure(_results(1)).axes[0]
    assert "one seed" in ax.get_title() and "std" not in ax.get_title()
    assert not any(c.has_yerr for c in ax.containers)
    assert [c.get_label() for c in ax.containers] == ["baseline", "sime"]
    lines = [c.lines[0] for c in ax.containers]
    assert not np.array_equal(lines[0].get_xdata(), lines[1].get_xdata())  # dodged apart
    assert all(not line.get_clip_on() for line in lines) and ax.get_ylim()[0] < 0  # markers at 0 show whole
    several = success_by_round_figure(_results(3)).axes[0]
    assert "3 seeds; bars: std over seeds" in several.get_title() and all(c.has_yerr for c in several.containers)


def test_trajectories_have_a_legend_and_say_whose_rollouts_they_are(tmp_path):
    results = _results(1)
    for arm, wins in (("baseline", [True, False]), ("sime", [False, False])):
        eps = [
            Episode({"obs": np.cumsum(np.ones((5, 3)), 0) * (a + 1)}, np.zeros((5, 4)), success=w, attempt=a, initial_state_id=0)
            for a, w in enumerate(wins)
        ]
        write_hdf5(tmp_path / "seed0" / "round0" / arm / "collect.hdf5", eps)
    axes = trajectory_figure(tmp_path, results).axes
    assert [t.get_text() for t in axes[-1].get_legend().get_texts()] == ["success", "failure", "start"]
    assert "π0's collection from state 0" in axes[0].get_title() and "1 of 2 attempts succeed" in axes[0].get_title()
    assert len(axes[0].get_xticks()) <= 6
