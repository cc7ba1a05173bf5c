"""Deployment: a learnt model as a program that runs without this package.

:func:`export` traces one problem's predictions, ``x (N, P) -> (N~(x), A~(x), u~_ns(x))``
(eq. 3, the rows, eq. 6's estimate; plus ``pi~(x)`` when a policy was learnt), with
``torch.export`` into an ``ExportedProgram`` of ATen operations and writes it:

* ``compiled=False``: ``torch.export.save`` — read back by ``torch.export.load(path).module()``
  in any Python with torch (no import of this package; the weights are inside). Portable, but
  each call runs the graph op by op in Python.
* ``compiled=True``: an AOTInductor package (``torch._inductor.aoti_compile_and_package``):
  the graph compiled to machine code (a C++ compiler is needed once, at export), loaded by
  ``torch._inductor.aoti_load_package(path)`` in Python or
  ``torch::inductor::AOTIModelPackageLoader`` in C++ — the form for a control loop.

Both take ``x`` of the model's dtype with ``P`` columns and any number of rows ``N >= 1`` (one
state: ``x[None]``) and return the outputs in the order of :func:`output_names`. ONNX was not
chosen: its exporter in torch 2.13 goes through the same ``torch.export`` graph and adds a
second runtime (onnxruntime) for no gain on a CPU controller; AOTInductor is torch's own
ahead-of-time path and keeps float64. Measured in ``experiments/export_bench.py``.

Not exported: batched models (export ``model[b]``) and Algorithm 1 models whose candidate rows
are a user's callable that ``torch.export`` cannot trace (the error says so).
"""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path

import torch
from torch import Tensor, nn

__all__ = ["export", "output_names", "METADATA"]

#: the name of the JSON description stored in the exported file (``torch.export`` extra file;
#: AOTInductor package metadata)
METADATA = "torch_constraints.json"


def output_names(model) -> list[str]:
    """The exported program's outputs, in order: ``N`` ``(N, Q, Q)``, ``A`` ``(N, S, Q)``,
    then ``u_ns`` ``(N, Q)`` if the model has a step-1 estimate and ``pi`` ``(N, Q)`` if it
    has a learnt policy."""
    names = ["N", "A"]
    if model.null_space_model is not None:
        names.append("u_ns")
    if model.policy_model is not None:
        names.append("pi")
    return names


class _Program(nn.Module):
    """One problem's predictions as a module of frozen copies (no parameters: buffers only, so
    the program's outputs carry no autograd graph)."""

    def __init__(self, model):
        super().__init__()
        self.cm = _frozen(model.constraint_model)
        self.ns = None if model.null_space_model is None else _frozen(model.null_space_model)
        self.pi = None if model.policy_model is None else _frozen(model.policy_model)
        self.rank = model.rank

    def forward(self, x: Tensor) -> tuple[Tensor, ...]:
        X = x[None]
        out = [self.cm.projection(X)[0], self.cm.constraint(X)[0, :, : self.rank]]
        if self.ns is not None:
            out.append(self.ns(X)[0])
        if self.pi is not None:
            out.append(self.pi(X)[0])
        return tuple(out)


def _frozen(module: nn.Module) -> nn.Module:
    m = copy.deepcopy(module)
    for p in m.parameters():
        p.requires_grad_(False)
    return m


def export(model, path: str | os.PathLike, *, compiled: bool = False) -> Path:
    """Write ``model`` (one problem) to ``path`` as a self-contained program (module docstring);
    returns the path. ``compiled``: an AOTInductor package instead of a ``torch.export`` file
    (compiles C++: seconds to a minute)."""
    from .model import LearnedConstraints

    if not isinstance(model, LearnedConstraints):
        raise TypeError(f"export takes a LearnedConstraints, got {type(model).__name__}")
    if model.batched:
        raise ValueError(f"export takes one problem; this model has B={model.batch_size}: export model[b]")
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a folder; give a file name, e.g. {path / 'model.pt2'}")
    if not path.parent.is_dir():
        raise FileNotFoundError(f"folder {path.parent} does not exist")
    program = _Program(model).eval()
    P = model.state_dim
    example = torch.zeros(2, P, dtype=model.dtype, device=model.device)
    # a centre as the example: a typical state, inside the data
    example[:] = model.constraint_model.basis.centres[0, :1]
    rows = torch.export.Dim("N", min=1, max=1 << 30)
    try:
        with torch.no_grad():
            ep = torch.export.export(program, (example,), dynamic_shapes=({0: rows},), strict=False)
    except Exception as e:  # torch's export errors have many types; say what failed
        what = " (its candidate rows, features=, may not be traceable)" if model.algorithm == 1 else ""
        raise RuntimeError(f"torch.export could not trace this model{what}: {type(e).__name__}: {e}") from e
    meta = {
        "format": "torch_constraints.export",
        "version": 1,
        "inputs": {"x": ["N", P], "dtype": str(model.dtype).replace("torch.", "")},
        "outputs": output_names(model),
        "rank": model.rank,
        "algorithm": model.algorithm,
        "state_dim": P,
        "action_dim": model.config["action_dim"],
    }
    text = json.dumps(meta)
    if compiled:
        _compile(ep, path, text)
    else:
        from ._files import atomic_write

        atomic_write(path, lambda f: torch.export.save(ep, f, extra_files={METADATA: text}))
    return path


# The AOTInductor build in a fresh interpreter: it imports setuptools, whose distutils shim
# fails in a process that imported the standard library's distutils first (a test suite, a
# notebook), and a failed C++ build leaves nothing behind in the caller.
_COMPILE = """
import sys, torch
from torch._inductor import aoti_compile_and_package
ep = torch.export.load(sys.argv[1])
meta = {"aot_inductor.metadata": {sys.argv[3]: sys.argv[4]}}
aoti_compile_and_package(ep, package_path=sys.argv[2], inductor_configs=meta)
"""


def _compile(ep, path: Path, meta: str) -> None:
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory(dir=path.parent, prefix=f".{path.stem}.") as tmp:
        program, package = Path(tmp) / "program.pt2", Path(tmp) / "package.pt2"  # must end in .pt2
        torch.export.save(ep, program)
        p = subprocess.run(
            [sys.executable, "-c", _COMPILE, os.fspath(program), os.fspath(package), METADATA, meta],
            capture_output=True,
            text=True,
        )
        if p.returncode != 0 or not package.is_file():
            tail = "\n".join(p.stderr.strip().splitlines()[-15:])
            raise RuntimeError(
                f"AOTInductor could not compile the exported program (needs a C++ compiler):\n{tail}"
            )
        os.replace(package, path)
