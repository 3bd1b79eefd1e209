"""The screen's selection rule (issue 17), fixed before the screen ran."""

import math

import pandas as pd

from repro.report.screen import choose_stage


def summary(rows):
    return pd.DataFrame(
        rows, columns=["stage", "method", "seeds", "success_rate", "heading_rule_success_rate"]
    )


def test_a_stage_qualifies_only_with_a_method_between_floor_and_ceiling():
    s = summary([(2, "dqn", 3, 0.95, 0.9), (2, "dqn_gru", 3, 1.0, 0.9), (3, "dqn", 3, 0.5, 0.95)])
    assert choose_stage(s)[0] == 3  # stage 2 sits at the ceiling


def test_of_two_qualifying_stages_the_heading_rule_decides():
    s = summary([(2, "dqn", 3, 0.3, 0.7), (3, "dqn", 3, 0.6, 0.4)])
    stage, why = choose_stage(s)
    assert stage == 3 and "weakest on stage 3" in why


def test_neither_qualifies_gives_stage_2():
    s = summary([(2, "dqn", 3, 0.05, math.nan), (3, "dqn", 3, 0.9, math.nan)])
    assert choose_stage(s)[0] == 2
