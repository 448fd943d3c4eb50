"""Fixtures shared by the test modules."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
# The tests that cost the paper's models (study plan, study.model_cost) run in one pytest process:
# model_cost is computed once per process (about 10 s of CPU for the four models).
PAPER_MODEL_COSTS = pytest.mark.xdist_group("paper-model-costs")


def pytest_collection_modifyitems(config, items):
    # Under `--dist loadgroup` a module's slow tests (Ray, training, processes) stay on one worker,
    # in order, so that its module-scoped fixtures (a trained model) are made once and a local
    # Ray goes on from one of its tests to the next;
    # the fast tests spread over every worker.
    # A test that names its group keeps it (tests of several modules that share a costly
    # per-process result: the paper models' costs).
    for item in items:
        if item.get_closest_marker("slow") and not item.get_closest_marker("xdist_group"):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))
    # The slow groups are handed out first and the fast tests after them, so that the fast ones
    # fill whichever worker finishes its groups first: with a long group handed out last (xdist
    # orders groups by their number of tests unless told not to: the Makefile's
    # --no-loadscope-reorder), one worker ran it alone for a minute and a half at the end.
    # Among the slow groups, the modules on the local Ray come last and together, so that a worker
    # goes from one to the next on the Ray it started (pytest_runtest_teardown) instead of
    # starting it again after each module between them that needs none (a start and a stop
    # cost ~9 s of 2 cores). The longest group, the rehearsal, starts a cluster of its own.
    on_ray = {item.module.__name__ for item in items if "local_ray" in item.fixturenames}
    items.sort(key=lambda item: (item.get_closest_marker("slow") is None,
                                 item.module.__name__ in on_ray))  # stable: file order kept


@pytest.hookimpl(wrapper=True)
def pytest_runtest_teardown(item, nextitem):
    # The local Ray stays up from a module that uses it into the next one that does (a start and
    # a stop cost ~5 s of 2 cores), and goes at the end of a module whose successor in this
    # process does not: an idle Ray's daemons would take their share of the cores from every
    # test after it.
    yield
    if nextitem is None or (getattr(nextitem, "module", None) is not getattr(item, "module", None)
                            and "local_ray" not in getattr(nextitem, "fixturenames", ())):
        _stop_local_ray()


@pytest.fixture(autouse=True)
def _torch_threads(request):
    """Under pytest-xdist the fast tests run one torch thread each: with torch's default of one
    thread per core, the workers would oversubscribe the cores. The slow tests (training among
    them) keep the default."""
    if os.environ.get("PYTEST_XDIST_WORKER") and not request.node.get_closest_marker("slow"):
        import torch

        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        yield
        torch.set_num_threads(threads)
    else:
        yield


@pytest.fixture(scope="session")
def model_cache(tmp_path_factory) -> str:
    """One TADPOL_CACHE per test process: the tiny models are written there on first use, once
    for every module that shares it."""
    return str(tmp_path_factory.mktemp("cache"))


@pytest.fixture(scope="session")
def tiny_model(model_cache):
    """`tiny_model(NAME)`: the folder of a tiny model (tiny-sd, tiny-clip, tiny-video, tiny-liv),
    written once per test process where the local profile looks for it."""
    from tadpol.rewards.profiles import TINY_SEED, tiny_dir
    from tadpol.rewards.tiny import write_tiny_model

    return lambda name: write_tiny_model(name, tiny_dir(model_cache), seed=TINY_SEED)


@pytest.fixture(scope="session")
def stand_in_hub(tmp_path_factory) -> Path:
    """The paper models' stand-ins in a hub cache (tadpol.rewards.stand_ins), written once per
    test session: seeded, so they are what any writing of them gives (their revisions too).
    Read it in place; copy it (`shutil.copytree(..., symlinks=True)`) to change it."""
    import fcntl

    from tadpol.rewards.stand_ins import write_stand_in_cache

    # Under xdist every worker's temp folder lies in one folder of the session's: the first
    # worker to ask writes the stand-ins there (4.5 CPU-s), the others wait on the lock and find them.
    root = tmp_path_factory.getbasetemp()
    hub = (root.parent if os.environ.get("PYTEST_XDIST_WORKER") else root) / "stand-in-hub"
    with open(f"{hub}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        write_stand_in_cache(hub)  # where they are written already: found, not written again
    return hub


@pytest.fixture(scope="module")
def local_ray(model_cache):
    """The test process's local Ray (loopback only), with the shared model cache: TADPOL_CACHE is
    set here and in the workers. Started where it is not up, and kept into the next module when
    that one uses it too (pytest_runtest_teardown). A module's reward services stop at its end:
    they are detached actors, found by name, and would otherwise serve the next module's tests."""
    import ray

    from tadpol.cluster import init_ray
    from tadpol.service import shutdown_services

    os.environ["TADPOL_CACHE"] = model_cache
    if not ray.is_initialized():
        init_ray(num_cpus=2, include_dashboard=False, log_to_driver=False,
                 runtime_env={"env_vars": {"TADPOL_CACHE": model_cache}})
    yield model_cache
    if ray.is_initialized():
        shutdown_services()


def _stop_local_ray() -> None:
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        ray.shutdown()


@pytest.fixture
def no_local_ray():
    """No Ray in the test process, for a test that starts a Ray of its own: the process's local
    Ray is stopped, and the next module that asks for `local_ray` starts it again."""
    _stop_local_ray()


def _in_process(main, args, capsys) -> subprocess.CompletedProcess:
    """`main(ARGS)` of a command, answered as a finished process (returncode, stdout, stderr)."""
    capsys.readouterr()
    code = main([str(a) for a in args])
    captured = capsys.readouterr()
    return subprocess.CompletedProcess(list(args), code, captured.out, captured.err)


@pytest.fixture
def tadpol_here(capsys):
    """`tadpol_here(*args)`: `tadpol ARGS` in-process (tadpol.cli.main, what the command runs),
    answered as a finished process. A Python start per case would be most of its time."""
    from tadpol.cli import main

    return lambda *args: _in_process(main, args, capsys)


@pytest.fixture
def refused(tadpol_here):
    """`refused(argv, *needles)`: `tadpol ARGV` exits with 2 and one line on stderr that holds
    every needle; returns that line. The CLI's contract for bad input, checked in one place."""

    def check(argv, *needles):
        done = tadpol_here(*argv)
        assert done.returncode == 2
        err = done.stderr.strip()
        assert len(err.splitlines()) == 1 and "Traceback" not in err, err
        for needle in needles:
            assert needle in err, err
        return err

    return check


@pytest.fixture
def study_here(capsys, monkeypatch):
    """`study_here(*args)`: `python -m study ARGS` in-process (study.__main__.main, what the
    command runs), from the repository root, for the commands that start no Ray: returns (exit
    code, stdout, stderr) and checks that Ray did not start. A Python start per case would be
    most of their time."""
    from study.__main__ import main

    monkeypatch.chdir(ROOT)
    _stop_local_ray()  # so that a command that starts Ray in-process is seen to

    def run(*args):
        done = _in_process(main, args, capsys)
        ray = sys.modules.get("ray")
        assert ray is None or not ray.is_initialized(), f"study {args[0]} started Ray in-process"
        return done.returncode, done.stdout, done.stderr

    return run
