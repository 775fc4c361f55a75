"""``MethodConfig.oracle_drop_flagged``: the label-quality oracle drops every kept sample of a
rollout whose episode the task flags, and nothing else; a task or source that cannot flag is
refused by name; the racing task flags exactly its expert's undesired episodes."""

from __future__ import annotations

import numpy as np
import pytest

from megadagger.il import METHODS, MethodConfigError, run_training
from megadagger.il.dataset import Status

from .rules_tasks import ScriptedTask


class FlaggingTask(ScriptedTask):
    """ScriptedTask whose episodes supervised by expert 1 are flagged as bad."""

    def episode_flagged(self) -> bool:
        return self.expert == 1


def _cfg(**kw):
    return METHODS["hg-dagger-filter"].with_(updates_per_round=1, hidden=(8,), control="expert",
                                             experts="round_robin", use_filter=False, **kw)


def test_the_flagged_experts_rollouts_are_dropped_and_the_others_kept():
    # three experts in turn, 4 steps each: rollouts 1 and 4 are expert 1's (flagged)
    task = FlaggingTask(4, num_experts=3, label=lambda e, t: 10.0 * (e + 1))
    res = run_training(task, _cfg(oracle_drop_flagged=True), 6, seed=0)
    ds = res.dataset
    status, expert = ds.column("status"), ds.column("expert_id")
    assert np.all(status[expert == 1] == Status.ORACLE_DROPPED)
    assert np.all(status[expert != 1] == Status.KEPT)
    # the training view holds only the unflagged experts' labels
    assert sorted(set(ds.column("action")[ds.training_rows(), 0].tolist())) == [10.0, 30.0]
    flags = [r["oracle_flagged"] for r in ds.rollouts]
    assert flags == [False, True, False, False, True, False]
    assert [r["num_kept"] for r in ds.rollouts] == [4, 0, 4, 4, 0, 4]
    # off, nothing is dropped and the records carry no flag
    plain = run_training(task, _cfg(), 6, seed=0).dataset
    assert np.all(plain.column("status") == Status.KEPT)
    assert all("oracle_flagged" not in r for r in plain.rollouts)


def test_a_task_that_cannot_flag_is_refused_by_name():
    with pytest.raises(MethodConfigError, match="episode_flagged"):
        run_training(ScriptedTask(3, num_experts=2), _cfg(oracle_drop_flagged=True), 2, seed=0)
    with pytest.raises(MethodConfigError, match="oracle_drop_flagged"):
        _cfg(oracle_drop_flagged="yes")


def test_a_recording_cannot_serve_the_oracle():
    from megadagger.il.offline import replay_refusal

    assert "oracle_drop_flagged" in replay_refusal(_cfg(oracle_drop_flagged=True))
    assert replay_refusal(_cfg()) is None


def test_the_racing_task_flags_exactly_its_experts_undesired_episodes():
    from megadagger.scenarios.task import RacingTask
    from megadagger.tracks import load_track

    task = RacingTask(load_track("twin-straights"), p_undesired=0.5, expert_seeds=(11, 12))
    seeds = np.arange(40)
    for e in range(2):
        want = task.experts[e].undesired_draws(seeds)
        got = []
        for s in seeds:
            task.reset(int(s), e)
            got.append(task.episode_flagged())
        assert got == want.tolist()
        assert 0 < sum(got) < len(seeds)  # both kinds occur, so the comparison can fail


def test_the_status_is_left_out_of_summaries_while_unused():
    from megadagger.experiments.units import dataset_summary

    task = FlaggingTask(2, num_experts=2)
    plain = dataset_summary(run_training(task, _cfg(), 2, seed=0).dataset)
    assert "status_oracle_dropped" not in plain
    used = dataset_summary(run_training(task, _cfg(oracle_drop_flagged=True), 2, seed=0).dataset)
    assert used["status_oracle_dropped"] == 2 and used["kept"] == 2
