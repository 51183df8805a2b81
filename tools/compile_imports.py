"""Write the bytecode of what jenga-stream imports, once, at the end of ``make setup``.

``make setup`` installs with ``pip --no-compile``: pip would otherwise byte-compile every
file of every wheel (all of torch, openvino, onnx...), one file at a time, most of which
nothing here imports. This script imports every module of the project, plus the modules
it imports lazily, with bytecode writing on (also where ``PYTHONDONTWRITEBYTECODE`` is set,
as on the CI machines, where nothing would otherwise ever be cached and every process
would compile its imports again). Anything left out is compiled when first imported, as
Python does anyway.

Run it with the venv's interpreter: ``python tools/compile_imports.py``.
"""

from __future__ import annotations

import importlib
import os
import pkgutil
import sys
import time

# Imported inside functions (the backends, export, quantisation, plots, rendering); pytest
# and its plugins for `make test`.
LAZY = (
    "onnx",
    "onnxruntime",
    "onnxruntime.quantization",
    "openvino",
    "torch.onnx",
    "torch.nn.utils.fusion",
    "matplotlib.pyplot",
    "pyrender",
    "trimesh",
    "yaml",
    "pytest",
    "xdist",
    "mypy",
)
PACKAGES = ("jenga_stream", "recorders")


def project_modules() -> list[str]:
    names: list[str] = []
    for package in PACKAGES:
        root = importlib.import_module(package)
        names.append(package)
        for info in pkgutil.walk_packages(root.__path__, prefix=f"{package}."):
            if not info.name.endswith("__main__"):
                names.append(info.name)
    return names


def main() -> int:
    sys.dont_write_bytecode = False
    os.environ.pop("PYTHONDONTWRITEBYTECODE", None)  # for the subprocesses imports start
    start = time.perf_counter()
    failed: list[str] = []
    for name in (*LAZY, *project_modules()):
        try:
            importlib.import_module(name)
        except Exception as exc:  # a warm-up: report, never fail the setup
            failed.append(f"{name} ({type(exc).__name__}: {exc})")
    print(f"compile_imports: {len(sys.modules)} modules in {time.perf_counter() - start:.1f} s")
    for line in failed:
        print(f"compile_imports: could not import {line}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
