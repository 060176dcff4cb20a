"""Crash safety, a short sample of ``make test-crash``: real processes killed with SIGKILL, then rerun."""

from __future__ import annotations

import crash_harness


def test_runs_killed_in_a_per_view_and_a_merged_stage_rerun_to_identical_outputs(tmp_path):
    tally = crash_harness.run_kills(
        2, seed=1, work=tmp_path, stages=["cloud", "register"], stop="register", say=lambda line: None
    )
    assert tally.ok, (tally.line(), tally.problems)
    assert tally.kills == 2 and tally.stages == {"cloud": 1, "register": 1}


def test_capture_killed_mid_view_leaves_no_partial_view_and_resumes(tmp_path):
    tally = crash_harness.run_capture_kills(1, seed=2, work=tmp_path, say=lambda line: None)
    assert tally.ok, (tally.line(), tally.problems)
    assert tally.kills == 1
