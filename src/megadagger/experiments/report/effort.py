"""Human effort: expert steps, takeovers and context switches per training rollout."""

from __future__ import annotations

from megadagger.experiments.report._base import ReportBase
from megadagger.experiments.report._format import METHOD_LABELS


class HumanEffort(ReportBase):
    """The human-effort section (rendered by :mod:`megadagger.experiments.effort`)."""

    def human_effort(self) -> None:
        """Expert steps, takeovers and context switches per training rollout, every method
        (:mod:`megadagger.experiments.effort`; read from the units' logs)."""
        from megadagger.experiments.effort import effort_lines, effort_rows

        self.md += effort_lines(effort_rows(self.out), lambda m: METHOD_LABELS.get(m, m), self.label)
