"""Human effort: expert steps, takeovers and context switches, counted per rollout and summarised.

Hand-made controller sequences with their counts worked out by hand; a rollout driven by such a
sequence; behaviour cloning's one takeover; a results directory with hand-written logs (one of
them older than the counts) summarised per method, and the report's table.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from megadagger.experiments.effort import effort_lines, effort_rows, summarise_effort
from megadagger.experiments.protocol import load_protocol
from megadagger.experiments.runner import plan_units
from megadagger.experiments.units import unit_dir
from megadagger.il import AlwaysExpert, SafetyFilter, StepResult, collect_rollout
from megadagger.il.collect import control_effort
from megadagger.il.gate import ControlRule

T, F = True, False


@pytest.mark.parametrize(("seq", "steps", "takeovers", "switches"), [
    ([], 0, 0, 0),
    ([F, F, F], 0, 0, 0),
    ([T, T, T], 3, 1, 0),        # behaviour cloning: the expert drives from the start
    ([F, T], 1, 1, 1),
    ([T, F], 1, 1, 1),
    ([T, F, T], 2, 2, 2),
    ([F, T, T, F, T], 3, 2, 3),
    ([F, T, F, T, F, T, F], 3, 3, 6),
    ([T, T, F, F, F, T, T, T, F], 5, 2, 3),
])
def test_counts_of_hand_made_sequences(seq, steps, takeovers, switches) -> None:
    assert control_effort(seq) == {"expert_steps": steps, "takeovers": takeovers,
                                   "context_switches": switches}
    assert control_effort(np.asarray(seq, bool)) == control_effort(seq)


class LineTask:
    """obs = [t]; ``unsafe_at``: the step whose transition has safety -1 (else +1)."""

    obs_dim, act_dim, num_experts = 1, 1, 1

    def __init__(self, steps: int, unsafe_at: int | None = None) -> None:
        self.steps, self.unsafe_at, self.t = steps, unsafe_at, 0

    def reset(self, seed: int, expert: int) -> np.ndarray:
        self.t = 0
        return np.zeros(1, np.float32)

    def expert_action(self) -> np.ndarray:
        return np.ones(1, np.float32)

    def step(self, action, expert_in_control) -> StepResult:
        sigma = -1.0 if self.t == self.unsafe_at else 1.0
        self.t += 1
        done = self.t >= self.steps
        return StepResult(np.array([float(self.t)], np.float32), done, "end" if done else None,
                          safety=sigma, progress=1.0)


class Sequence(ControlRule):
    def __init__(self, seq: list[bool]) -> None:
        self.seq, self.t = seq, 0

    def expert_in_control(self, obs, novice_action, expert_action, rng) -> bool:
        v = self.seq[self.t]
        self.t += 1
        return v


class Zero:
    def predict(self, obs):
        return np.zeros(1, np.float32)


def _meta(task, rule, **kw):
    ro = collect_rollout(task, Zero(), 0, rule, seed=0, rng=np.random.default_rng(0), **kw)
    return {k: ro.meta[k] for k in ("num_steps", "expert_steps", "takeovers", "context_switches")}


def test_a_rollout_counts_every_step_it_ran() -> None:
    seq = [F, T, T, F, F, T, F, T]
    # only the expert's steps are recorded, but the counts follow every step
    assert _meta(LineTask(8), Sequence(seq)) == {"num_steps": 8, "expert_steps": 4,
                                                 "takeovers": 3, "context_switches": 5}
    assert _meta(LineTask(5), AlwaysExpert()) == {"num_steps": 5, "expert_steps": 5,
                                                  "takeovers": 1, "context_switches": 0}


def test_a_rollout_stopped_by_the_filter_counts_up_to_the_unsafe_step() -> None:
    seq = [F, T, F, T, T, T, F, T]
    # step 3 is unsafe and recorded: the rollout ends there, after steps 0..3
    got = _meta(LineTask(8, unsafe_at=3), Sequence(seq), safety_filter=SafetyFilter(0.0, 1))
    assert got == {"num_steps": 4, "expert_steps": 2, "takeovers": 2, "context_switches": 3}


def test_summary_is_per_rollout_and_unknown_for_older_logs() -> None:
    new = [{"expert_steps": 10, "takeovers": 2, "context_switches": 4},
           {"expert_steps": 4, "takeovers": 1, "context_switches": 1}]
    assert summarise_effort(new) == {"rollouts": 2.0, "expert_steps": 7.0, "takeovers": 1.5,
                                     "context_switches": 2.5}
    old = [{"expert_steps": 9}]
    assert summarise_effort(new + old) == {"rollouts": 3.0, "expert_steps": 23 / 3,
                                           "takeovers": None, "context_switches": None}
    assert summarise_effort([])["expert_steps"] is None


def _log(path, recs) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps({"rollout": i, **r}) + "\n" for i, r in enumerate(recs)))


def test_effort_rows_and_table_from_a_results_directory(tmp_path) -> None:
    p = load_protocol("method-comparison", "tiny", {"methods": ["hg-dagger", "bc"], "trials": 2})
    (tmp_path / "manifest.json").write_text(json.dumps({"protocols": {p.name: p.model_dump(mode="json")}}))
    units = {(pu.unit.method, pu.unit.trial): pu.unit.uid for pu in plan_units(p)}
    # hg-dagger: two trials of two rollouts; bc: one trial only, written before the counts
    _log(unit_dir(tmp_path, units["hg-dagger", 0]) / "log.jsonl",
         [{"expert_steps": 6, "takeovers": 2, "context_switches": 3},
          {"expert_steps": 2, "takeovers": 1, "context_switches": 2}])
    _log(unit_dir(tmp_path, units["hg-dagger", 1]) / "log.jsonl",
         [{"expert_steps": 0, "takeovers": 0, "context_switches": 0},
          {"expert_steps": 4, "takeovers": 3, "context_switches": 5}])
    _log(unit_dir(tmp_path, units["bc", 0]) / "log.jsonl", [{"expert_steps": 30}, {"expert_steps": 50}])
    for key in (("hg-dagger", 0), ("hg-dagger", 1), ("bc", 0)):
        (unit_dir(tmp_path, units[key]) / "result.json").write_text("{}")
    # bc trial 1 is still running: its log must not count (the report shows finished units only)
    _log(unit_dir(tmp_path, units["bc", 1]) / "log.jsonl", [{"expert_steps": 1000}])
    rows = effort_rows(tmp_path)
    by = {r["method"]: r for r in rows}
    assert [r["method"] for r in rows] == ["hg-dagger", "bc"]  # the protocol's order
    assert by["hg-dagger"] == {"experiment": "method-comparison", "setting": "", "track": by["hg-dagger"]["track"],
                               "method": "hg-dagger", "trials": 2, "rollouts": 4, "expert_steps": 3.0,
                               "takeovers": 1.5, "context_switches": 2.5}
    assert (by["bc"]["trials"], by["bc"]["expert_steps"], by["bc"]["takeovers"]) == (1, 40.0, None)
    lines = effort_lines(rows, str.upper, lambda t: "TRACK")
    assert lines[0] == "## Human effort\n"
    assert "| method-comparison | — | TRACK | HG-DAGGER | 2 | 4 | 3.0 | 1.50 | 2.50 |" in lines
    assert "| method-comparison | — | TRACK | BC | 1 | 2 | 40.0 | — | — |" in lines
    assert effort_lines([], str, str) == []
    assert effort_rows(tmp_path / "nowhere") == []
