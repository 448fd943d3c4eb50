"""Download the wheels a CUDA machine without network access needs for the reward benchmark's GPU
rows (`benchmarks/gpu_reward_bench.sh`) into .wheels/.

The target: Python 3.12 with a CUDA build of PyTorch, numpy, pandas and transformers already
installed, but not diffusers, gymnasium or MuJoCo, and no package index to fetch them from. The
versions are this environment's own. transformers and huggingface_hub are left to that machine:
newer ones would bring newer dependencies of their own (httpx2, kernels).

    python benchmarks/gpu_wheels.py            # then, on the GPU machine, with .wheels/ in the
                                               # repository's root: bash benchmarks/gpu_reward_bench.sh

Ray is not among them: the GPU rows are the benchmark's in-process ones (`reward_service.py
--direct-only`), which need no Ray.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from importlib import metadata
from pathlib import Path

# What `import tadpol.rewards` and the Stable Diffusion backbone need beyond that machine's image.
PACKAGES = ("diffusers", "gymnasium", "farama-notifications", "mujoco", "mujoco-core",
            "mujoco-studio", "glfw", "PyOpenGL")
PLATFORMS = ("manylinux2014_x86_64", "manylinux_2_17_x86_64", "manylinux_2_28_x86_64")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=".wheels")
    p.add_argument("--python-version", default="3.12", help="the GPU machine's Python")
    args = p.parse_args()
    pins = []
    for name in PACKAGES:
        try:
            pins.append(f"{name}=={metadata.version(name)}")
        except metadata.PackageNotFoundError:
            print(f"error: {name} is not installed here (run `make install` first)", file=sys.stderr)
            return 2
    out = Path(args.out)
    out.mkdir(exist_ok=True)
    cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", "--only-binary=:all:",
           "--python-version", args.python_version, "--dest", str(out)]
    for platform in PLATFORMS:
        cmd += ["--platform", platform]
    if subprocess.run(cmd + pins).returncode != 0:
        print("error: pip could not download the wheels (see above)", file=sys.stderr)
        return 2
    wheels = sorted(out.glob("*.whl"))
    mib = sum(w.stat().st_size for w in wheels) / 2 ** 20
    for w in wheels:
        print(f"{w.stat().st_size / 2 ** 20:6.1f} MiB  {w.name}")
    print(f"{mib:.1f} MiB in {len(wheels)} wheels in {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
