"""The committed results regenerate: `make figures` on the committed data/ writes exactly
the committed paper_tables/table_iv.csv (and claims.md)."""

import io
import re
import subprocess
import tarfile
from pathlib import Path

import pytest

from repro.report import make_all

ROOT = Path(__file__).resolve().parents[1]
DATA, TABLES = ROOT / "data", ROOT / "paper_tables"


def _committed(path: Path) -> bool:
    out = subprocess.run(
        ["git", "ls-files", "--error-unmatch", str(path)], cwd=ROOT, capture_output=True
    )
    return out.returncode == 0


def _ls(*patterns: str) -> list[str]:
    out = subprocess.run(
        ["git", "ls-files", *patterns], cwd=ROOT, capture_output=True, text=True, check=True
    )
    return out.stdout.split()


@pytest.mark.skipif(
    not _committed(TABLES / "table_iv.csv"),
    reason="no committed results yet (issue 7 commits them)",
)
def test_make_figures_regenerates_every_committed_table_and_figure(tmp_path, monkeypatch):
    # From the committed data alone (HEAD's: a run in progress in this checkout must not count), at
    # the same relative path as `make figures` (the tables name their data directory).
    archive = subprocess.run(
        ["git", "archive", "HEAD", "data"], cwd=ROOT, capture_output=True, check=True
    ).stdout
    safe = {"filter": "data"} if hasattr(tarfile, "data_filter") else {}  # Python >= 3.10.12
    tarfile.open(fileobj=io.BytesIO(archive)).extractall(tmp_path, **safe)
    monkeypatch.chdir(tmp_path)
    make_all(Path("data"), Path("out/figures"), Path("out/paper_tables"))
    made = {
        str(p.relative_to(tmp_path / "out")) for p in (tmp_path / "out").rglob("*") if p.is_file()
    }
    # The GIFs are made by `make gifs` (rendering), checked against data/ below.
    committed = [n for n in _ls("paper_tables", "figures") if not n.endswith(".gif")]
    assert sorted(made) == sorted(committed)  # nothing committed is stale or missing
    for name in committed:
        assert (tmp_path / "out" / name).read_bytes() == (ROOT / name).read_bytes(), name


@pytest.mark.skipif(
    not _committed(ROOT / "REPRODUCTION.md"), reason="no committed report yet (issue 7)"
)
def test_the_report_quotes_the_committed_tables():
    from repro.report.embed import stale_blocks

    text = (ROOT / "REPRODUCTION.md").read_text()
    for name in ("paper_tables/table_iv.md", "paper_tables/claims.md"):
        assert f"<!-- BEGIN GENERATED {name} -->" in text, name
    assert stale_blocks(ROOT / "REPRODUCTION.md", ROOT) == []


# The README's numbers are quoted from generated files: the results table and the GIF
# captions. Outside those blocks it states no measured result, so none can go stale.
README_BLOCKS = ("paper_tables/headline.md", "figures/gifs/captions.md")
GENERATED = re.compile(r"<!-- BEGIN GENERATED (\S+) -->.*?<!-- END GENERATED \1 -->", re.DOTALL)
FENCE = re.compile(r"^```.*?^```", re.DOTALL | re.MULTILINE)
# A success rate or a time to goal written by hand: "87%", "7.3 s", "100/100".
RESULT = re.compile(r"\d+(\.\d+)?\s?%|\d+\.\d+ s\b|\d+/\d+ goals")


@pytest.mark.skipif(not _committed(ROOT / "README.md"), reason="no committed README")
def test_the_readme_quotes_every_number_it_states_from_generated_files():
    from repro.report.embed import stale_blocks

    text = (ROOT / "README.md").read_text()
    for name in README_BLOCKS:
        assert f"<!-- BEGIN GENERATED {name} -->" in text, name
    assert stale_blocks(ROOT / "README.md", ROOT) == []
    prose = FENCE.sub("", GENERATED.sub("", text))
    assert not [m.group(0) for m in RESULT.finditer(prose)]
    assert len(text.splitlines()) <= 170  # a front page; the rest is in docs/


def _pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def test_every_relative_link_of_the_readme_and_docs_resolves():
    for page in _pages():
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
            if "://" in target:
                continue
            assert (page.parent / target).exists(), f"{page.name}: {target}"
        for target in re.findall(r'src="([^"]+)"', page.read_text()):
            assert (page.parent / target).exists(), f"{page.name}: {target}"


def test_the_readme_and_docs_speak_to_a_user():
    # Words that only make sense inside the project's history.
    internal = re.compile(
        r"\bissue \d+|\bsittings?\b|project machine|(first|second) reproduction|"
        r"\b[0-9a-f]{7}\b(?=`)",
        re.IGNORECASE,
    )
    for page in _pages():
        found = [m.group(0) for m in internal.finditer(page.read_text())]
        assert not found, f"{page.name}: {found}"


def _show(name: str) -> bytes:
    """A file as committed (HEAD), whatever a grid in progress does to this checkout."""
    return subprocess.run(
        ["git", "show", f"HEAD:{name}"], cwd=ROOT, capture_output=True, check=True
    ).stdout


# A committed run is current when the code computes it today, bit for bit: its numerics
# version (repro.numerics, guarded by tests/test_fingerprints.py) is this code's. A change of
# the source text alone (a comment, a refactor) keeps every run current; a declared numerics
# bump fails here, naming every run to retrain.


@pytest.mark.skipif(not _ls("data/*manifest.json"), reason="no committed runs")
def test_every_committed_run_is_finished_and_of_this_codes_numerics():
    import json

    from repro import numerics

    names = _ls("data/*manifest.json")  # git's pathspec * spans directories
    stale = []
    for name in names:
        manifest = json.loads(_show(name))
        assert manifest["status"] == "finished", name
        if numerics.numerics_of(manifest["versions"]) != numerics.NUMERICS:
            stale.append(f"{name} ({numerics.describe(manifest['versions'])})")
    assert not stale, (
        f"{len(stale)} of {len(names)} committed runs are not of numerics "
        f"{numerics.NUMERICS}; retrain them: " + ", ".join(stale)
    )


@pytest.mark.skipif(not _ls("data/conditions/*/eval_*.json"), reason="no committed sweep")
def test_every_committed_sweep_evaluation_is_of_a_committed_checkpoint():
    # A conditions evaluation names its run by (source, method, seed, checkpoint) and records
    # the checkpoint's hash: once a grid is retrained, its old evaluations must leave with it
    # (or be recomputed), or the sweep's tables would describe runs no longer in data/.
    import hashlib
    import json

    from repro.runs import run_dir

    names = [n for n in _ls("data/conditions/*/eval_*.json") if "/baselines/" not in n]
    if not names:  # the heading rule's alone: nothing to check, so do not pass
        pytest.skip("no committed sweep evaluation of a trained run")
    committed = set(_ls("data/*checkpoint_*.pt"))
    stale = []
    for name in names:
        spec = json.loads(_show(name))
        runs = "data/runs" if spec["source"] == "runs" else f"data/{spec['source']}/runs"
        ckpt = f"{run_dir(runs, spec['method'], spec['seed'])}/checkpoint_{spec['checkpoint']}.pt"
        if ckpt not in committed:
            stale.append(f"{name}: {ckpt} is not committed")
        elif hashlib.sha256(_show(ckpt)).hexdigest() != spec["checkpoint_sha256"]:
            stale.append(f"{name}: evaluated another {ckpt}")
    assert not stale, f"{len(stale)} of {len(names)} sweep evaluations, e.g. {stale[0]}"


CKPTS = (500, 1000, 3000)  # the main grid's checkpoints
CURVE = DATA / "supplementary" / "dqn_checkpoints" / "runs" / "dqn"


def _committed_curve_runs() -> list[Path]:
    return sorted(p.parent for p in CURVE.glob("seed*/manifest.json") if _committed(p))


@pytest.mark.skipif(not _committed_curve_runs(), reason="no committed checkpoint-curve run")
def test_retraining_with_other_checkpoints_reproduces_the_committed_runs():
    # `make checkpoint-curve` trained the DQN seeds again, in other lockstep groups, with an
    # evaluation every 100 episodes: a run is a function of (config, seed) only, so each log
    # and the shared evaluations are the main grid's, byte for byte.
    names = ["episodes.csv"] + [f"{kind}_{n}.csv" for kind in ("eval", "paths") for n in CKPTS]
    for curve in _committed_curve_runs():
        main = DATA / "runs" / "dqn" / curve.name
        for name in names:
            assert (curve / name).read_bytes() == (main / name).read_bytes(), (curve.name, name)


@pytest.mark.skipif(
    not _committed(DATA / "conditions" / "conditions.json"), reason="no committed sweep yet"
)
def test_a_committed_conditions_evaluation_is_what_the_current_code_computes(tmp_path):
    # The sweep's cache is keyed on the evaluation code's hash and the evaluation task; this
    # recomputes committed files with the code as it is, on the first 20 of the 100 cases:
    # the heading rule under high latency (where skip 10 fails), an ideal-task run under the
    # ROS-Gazebo profile, and a run trained on stage 3 under `ideal` (stage 1: a condition
    # names its stage, it does not inherit the run's).
    import json

    import pandas as pd

    from repro import conditions as C
    from repro.runs import run_dir

    for cond, source, method, seed, ckpt in (
        ("ros_gazebo_C0.3", "baselines", "heading_rule_skip10", 0, 0),
        ("ros_gazebo", "runs", "dqn_gru_skip", 0, 3000),
        ("ideal", "ros_gazebo_stage3", "dqn_gru", 0, 3000),
    ):
        condition = next(c for c in C.conditions() if c.name == cond)
        runs = DATA / "runs" if source == "runs" else DATA / source / "runs"
        run = None if source == "baselines" else str(run_dir(runs, method, seed))
        item = C.Item(condition, source, method, seed, ckpt, run)
        committed = item.path(DATA)
        if source != "baselines" and not committed.exists():
            continue  # a retrained grid whose sweep has not been rerun yet (issue 17)
        assert C._is_current(item, DATA, 100), "the committed sweep is stale for this code"
        spec = json.loads(committed.with_suffix(".json").read_text())
        if source == "ros_gazebo_stage3":
            assert (spec["task"]["stage"], spec["task"]["profile"]) == (1, "ideal")
        C.evaluate_item(item, str(tmp_path), 20)
        fresh = pd.read_csv(item.path(tmp_path))
        pd.testing.assert_frame_equal(fresh, pd.read_csv(committed).head(20))


@pytest.mark.skipif(not _ls("figures/gifs/*.gif"), reason="no committed GIFs")
def test_the_committed_gifs_show_the_committed_evaluation():
    # A GIF records in its comment the checkpoint it was made from (sha256) and each case's
    # steps and outcome: once a grid is retrained, a GIF not redrawn by `make gifs` fails
    # here, as its caption (figures/gifs/captions.md, from the evaluation rows) would not.
    import json

    import imageio.v3 as iio
    import pandas as pd

    from repro.record import read_gif_provenance
    from repro.report import gifs

    names = {gifs.gif_name(m) for m in gifs.METHODS}
    assert {Path(n).name for n in _ls("figures/gifs/*.gif")} == names
    for method in gifs.METHODS:
        run = DATA / "runs" / method / f"seed{gifs.SEED}"
        manifest = json.loads(_show(f"data/runs/{method}/seed{gifs.SEED}/manifest.json"))
        checkpoint = f"checkpoint_{gifs.CHECKPOINT}.pt"
        evaluation = pd.read_csv(run / f"eval_{gifs.CHECKPOINT}.csv").set_index("case")
        row = evaluation.loc[gifs.CASE]
        outcome = "success" if row["success"] else "collision" if row["collided"] else "timeout"
        path = ROOT / "figures" / "gifs" / gifs.gif_name(method)
        told = read_gif_provenance(path)
        assert told["checkpoint_sha256"] == manifest["files"][checkpoint]["sha256"], method
        assert told["cases"] == [
            {"case": gifs.CASE, "steps": int(row["steps"]), "outcome": outcome}
        ], method
        frames = iio.imread(path, index=None)  # a standard GIF: one call reads every frame
        assert frames.shape[0] == row["steps"] + 1, method
