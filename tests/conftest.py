"""Fixtures shared by the test modules."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def pytest_collection_modifyitems(config, items):
    # Under `--dist loadgroup` a module's slow tests (Ray, training, processes) stay on one worker,
    # in order, so that its module-scoped fixtures (a local Ray, a trained model) are made once;
    # the fast tests spread over every worker.
    for item in items:
        if item.get_closest_marker("slow"):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))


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
def worker_cache(tmp_path_factory):
    """One model cache per pytest worker: the tiny models are written once, on first use, and
    read by every module after (TADPOL_CACHE, here and in the Ray workers)."""
    cache = str(tmp_path_factory.mktemp("cache"))
    os.environ["TADPOL_CACHE"] = cache
    return cache


@pytest.fixture(scope="session")
def _ray_of_this_worker():
    yield
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        ray.shutdown()


@pytest.fixture(scope="module")
def local_ray(worker_cache, _ray_of_this_worker):
    """A local Ray (loopback only), one per pytest worker: the first module that asks starts it
    and the next ones find it (a start and its stop are ~10 s of a 2-core machine, once per
    module before). A test that needs a Ray of another shape stops it; the next module that asks
    starts it again. Each module's reward services are stopped at its end, so the next module
    starts from none. Yields the model cache."""
    import ray

    from tadpol.cluster import init_ray
    from tadpol.service import shutdown_services

    if not ray.is_initialized():
        init_ray(num_cpus=2, include_dashboard=False, log_to_driver=False,
                 runtime_env={"env_vars": {"TADPOL_CACHE": worker_cache}})
    yield worker_cache
    shutdown_services()


@pytest.fixture
def refused(capsys):
    """`refused(argv, *needles)`: `tadpol ARGV` exits with 2 and one line on stderr that holds
    every needle; returns that line. The CLI's contract for bad input, checked in one place."""
    from tadpol.cli import main

    def check(argv, *needles):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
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

    def run(*args):
        ray = sys.modules.get("ray")
        was_up = ray is not None and ray.is_initialized()
        capsys.readouterr()
        with pytest.MonkeyPatch.context() as patch:
            if was_up:
                # This worker's Ray is up (local_ray): the command must not see it, nor ask for
                # one. The project starts or joins Ray through init_ray or ray.init, most after
                # asking ray.is_initialized().
                def no_ray(*_, **__):
                    raise AssertionError(f"study {args[0]} started Ray in-process")

                patch.setattr(ray, "is_initialized", lambda: False)
                patch.setattr(ray, "init", no_ray)
                patch.setattr("tadpol.cluster.init_ray", no_ray)
            code = main(list(args))
        captured = capsys.readouterr()
        ray = sys.modules.get("ray")
        assert ray is None or ray.is_initialized() == was_up, f"study {args[0]} started Ray in-process"
        return code, captured.out, captured.err

    return run
