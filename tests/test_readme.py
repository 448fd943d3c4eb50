"""The README's claims about the project, checked against the project: its first two commands are
the ones CI and a newcomer run, every make target and subcommand it names exists, every file it
links to is there, and it stays an entry point (under 10 KB)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest
from conftest import ROOT

README = (ROOT / "README.md").read_text()
DOCS = ["README.md", "results/README.md", "sweeps/README.md"]


def test_it_starts_with_the_two_commands_and_ci_runs_the_second():
    first_block = README.split("```")[1]
    commands = [line.split("#")[0].strip() for line in first_block.splitlines()[1:] if line.strip()]
    assert commands == ["make table1", "make test"]
    ci = (ROOT / ".ci" / "run").read_text()
    assert re.search(r"^make test\b", ci, re.M), "CI must call the README's test command"


def test_it_is_an_entry_point_not_a_notebook():
    assert len(README.encode()) < 10_000  # under 10 KB, read either way (kB or KiB)


def test_every_make_target_it_names_exists():
    makefile = (ROOT / "Makefile").read_text()
    targets = set(re.findall(r"^([a-z0-9][a-z0-9-]*):", makefile, re.M))
    named = set(re.findall(r"\bmake ([a-z0-9][a-z0-9-]*)", README))
    assert named and named <= targets, named - targets


def test_the_sweeps_readme_lists_every_sweep_with_a_make_target_that_runs_it():
    listing = (ROOT / "sweeps" / "README.md").read_text()
    rows = dict(re.findall(r"^\| `([a-z0-9-]+)\.yaml` \|.*`make ([a-z0-9-]+)` \|$", listing, re.M))
    sweeps = {p.stem for p in (ROOT / "sweeps").glob("*.yaml") if p.stem != "profiles"}
    assert set(rows) == sweeps, set(rows) ^ sweeps
    for sweep, target in rows.items():  # what the target would run (make -n runs nothing)
        dry = subprocess.run(["make", "-n", target], cwd=ROOT, capture_output=True, text=True)
        runs = (f"study run sweeps/{sweep}.yaml" in dry.stdout
                or re.search(rf"for sweep in [^;]*\b{sweep}\b[^;]*; do\s.*study run sweeps/\$sweep\.yaml",
                             dry.stdout, re.S))
        assert dry.returncode == 0 and runs, (sweep, target, dry.stdout, dry.stderr)


@pytest.mark.parametrize("program, pattern", [
    ("study.__main__", r"python -m study ([a-z0-9-]+)"),
    ("tadpol.cli", r"(?:^|`)tadpol ([a-z0-9-]+)"),
])
def test_every_subcommand_it_names_exists(program, pattern, capsys):
    """`PROGRAM NAME --help` exits with 0 for every NAME the README shows (in-process: the
    same parser and help text as from a shell, without a Python start per name)."""
    import importlib

    main = importlib.import_module(program).main
    named = set(re.findall(pattern, README, re.M))
    assert named
    for name in sorted(named):
        with pytest.raises(SystemExit) as done:
            main([name, "--help"])
        assert done.value.code == 0, (name, capsys.readouterr().err[-500:])
        assert "usage:" in capsys.readouterr().out, name


@pytest.mark.parametrize("doc", DOCS)
def test_every_relative_link_points_at_a_file_in_the_repository(doc):
    path = ROOT / doc
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", path.read_text())
    relative = [link for link in links if not re.match(r"[a-z]+://", link)]
    for link in relative:
        target = (path.parent / link).resolve()
        assert target.is_relative_to(ROOT), f"{doc} links outside the repository: {link}"
        assert target.exists(), f"{doc} links to a missing file: {link}"


# What points outside the project: a tracker that does not ship with it, folders beside the
# checkout, the machine a run happened on, temporary folders (Ray's own /tmp/ray is its real path).
OUTSIDE = re.compile(r"\bissue \d+|\.\./shared|this VM|/work/|/tmp/(?!ray\b)", re.I)


def committed_texts() -> list[Path]:
    """Every committed file a reader reads: code, docs, sweeps, results, the Makefile."""
    listed = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    names = listed.stdout.split() if listed.returncode == 0 else [
        str(p.relative_to(ROOT)) for p in ROOT.rglob("*") if ".venv" not in p.parts and ".git" not in p.parts]
    return [ROOT / n for n in names
            if n.endswith((".md", ".py", ".yaml", ".toml", ".csv")) or n in ("Makefile", ".ci/run")]


def test_the_project_speaks_of_itself_alone():
    texts = committed_texts()
    assert any(p.name == "README.md" for p in texts)
    this = Path(__file__).resolve()
    found = [f"{p.relative_to(ROOT)}: {m.group(0)}" for p in texts if p.resolve() != this and p.is_file()
             for m in [OUTSIDE.search(p.read_text(errors="replace"))] if m]
    assert not found, found
