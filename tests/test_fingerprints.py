"""The guard of the numerics contract: today's code computes the pinned fingerprints.

Every method in every training regime, on both update paths, plus the heading rule per
regime (``repro.fingerprints``); about a minute on 2 cores with a warm compile cache.
"""

import dataclasses
import json
from pathlib import Path

import pytest

from repro import config, fingerprints, numerics

PINS = fingerprints.read_pins(Path(__file__).with_name("fingerprints.json"))
PLATFORM = PINS["platforms"].get(numerics.platform_key())
NO_PINS = (
    f"no pinned fingerprints for this platform ({numerics.platform_key()}): on it, "
    "`python -m repro fingerprints --write` adds them to tests/fingerprints.json (commit it)"
)


def test_every_entry_is_pinned_with_every_component():
    for platform in PINS["platforms"].values():
        entries = platform["entries"]
        expected = {fingerprints.entry_name(*e) for e in fingerprints.entries()}
        assert set(entries) == expected
        for name, hashes in entries.items():
            parts = {"evaluation"} if "heading_rule" in name else set(fingerprints.COMPONENTS)
            assert set(hashes) == parts, name


@pytest.mark.skipif(PLATFORM is None, reason=NO_PINS)
def test_the_code_computes_the_pinned_fingerprints():
    computed = fingerprints.compute(jobs=2)
    assert fingerprints.uncovered(computed) == []  # every tiny run did what it must
    problems = fingerprints.check(PINS, computed)
    assert not problems, problems[0]


@pytest.mark.skipif(PLATFORM is None, reason=NO_PINS)
def test_a_changed_number_on_the_training_path_fails_with_the_remedy(monkeypatch):
    # The default discount of the plain DQN, as a contributor might change it by mistake.
    dqn = config.METHODS["dqn"]
    monkeypatch.setitem(config.METHODS, "dqn", dataclasses.replace(dqn, gamma=0.98))
    entry = ("ideal-stage1", "dqn", "autograd", "paper")
    computed = fingerprints.compute([entry], jobs=1)
    pinned = {fingerprints.entry_name(*entry): PLATFORM["entries"]["ideal-stage1/dqn/autograd"]}
    problems = fingerprints.check(
        {**PINS, "platforms": {numerics.platform_key(): {"entries": pinned}}}, computed
    )
    assert len(problems) == 1 and "ideal-stage1/dqn/autograd: checkpoint, episodes" in problems[0]
    assert "bump NUMERICS" in problems[0] and "it is a bug" in problems[0]


def test_pins_of_another_numerics_version_are_refused(tmp_path):
    stale = {**PINS, "numerics": numerics.NUMERICS - 1}
    (problem,) = fingerprints.check(stale, {})
    assert "python -m repro fingerprints --write" in problem


def test_writing_pins_keeps_other_platforms_and_a_bump_voids_them(tmp_path, monkeypatch):
    path = tmp_path / "pins.json"
    other = {"fields": {}, "written_by": "x", "entries": {"a": {"evaluation": "0"}}}
    path.write_text(
        json.dumps({"format": 1, "numerics": numerics.NUMERICS, "platforms": {"other": other}})
    )
    computed = {"b": {"hashes": {"evaluation": "1"}}}
    pins = fingerprints.write_pins(computed, path, written_by="test")
    assert set(pins["platforms"]) == {"other", numerics.platform_key()}
    monkeypatch.setattr(numerics, "NUMERICS", numerics.NUMERICS + 1)
    pins = fingerprints.write_pins(computed, path, written_by="test")
    assert set(pins["platforms"]) == {numerics.platform_key()}
    assert json.loads(path.read_text())["numerics"] == numerics.NUMERICS
