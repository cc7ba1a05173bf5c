"""The ``torch-constraints`` command line (also ``python -m torch_constraints``).

Subcommands:

* ``fit DATA --out MODEL``: learn ``u~_ns`` (eq. 6), the rows of ``A~`` and the rank (eq. 10)
  from a recording (:func:`torch_constraints.io.read_recording`); Algorithm 2 (RBF rows) by
  default, Algorithm 1 with ``--features jacobian`` (candidate rows: the geometric Jacobian of
  ``--link`` of ``--urdf`` at ``q = x``). Writes ``MODEL`` and the sidecar ``MODEL.json``.
* ``evaluate MODEL DATA``: rank, eq. (10) on ``DATA`` and, where ``DATA`` holds ground truth,
  NPPE (eq. 14), NPOE (eq. 15), NNCE (eq. 16).
* ``inspect MODEL``: rank, options, eq. (10) per rank and the learnt rows at a state.
* ``predict MODEL DATA --out OUT``: ``N~``, ``A~`` and ``u~_ns`` at each state of ``DATA``
  (``.npz`` or ``.csv``).

``fit --members K`` learns a seed ensemble (:func:`~torch_constraints.learn_ensemble`) and
saves it as the folder ``MODEL``; ``evaluate``, ``predict`` and ``inspect`` take such a folder.

Bad input (files, columns, values, options) exits with status 2 and one line on stderr,
``torch-constraints: error: <reason>`` (set ``TORCH_CONSTRAINTS_DEBUG=1`` for the traceback).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time
from pathlib import Path

from ._files import atomic_write
from .choices import CENTRES, METHODS, REFINES, ROW_MODELS

PROG = "torch-constraints"
METRICS = (("NPPE", "eq. 14", ("N", "pi")), ("NPOE", "eq. 15", ("u_ns",)), ("NNCE", "eq. 16", ("u_ns",)))
SIDECAR_FORMAT = "torch_constraints.cli.model"
#: how fit and evaluate name eq. (10)'s one unit (evaluation.eq10_per_point)
EQ10_UNIT = "per point, in units of mean ||u||^2"


class CLIError(Exception):
    """Bad input: reported as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line (``torch-constraints: error: ...``), exit status 2."""

    def error(self, message: str):
        self.exit(2, f"{PROG}: error: {_one_line(message)} (see '{self.prog} --help')\n")


class _Help(argparse.HelpFormatter):
    """Shows an option's default where it has one (not None/False) and the help does not."""

    def _get_help_string(self, action):
        h = action.help or ""
        if (
            action.option_strings
            and "default" not in h
            and action.default not in (None, False, "==SUPPRESS==")
        ):
            h += " (default: %(default)s)"
        return h


class _RawHelp(_Help, argparse.RawDescriptionHelpFormatter):
    """:class:`_Help` that keeps the description's and epilog's line breaks."""


def _one_line(msg) -> str:
    return " ".join(str(msg).split())


@contextlib.contextmanager
def _user_errors(what: str | None = None):
    """Turn the library's input errors (ValueError, TypeError, FileNotFoundError) into CLIError."""
    try:
        yield
    except (ValueError, TypeError, FileNotFoundError) as e:
        raise CLIError(f"{what}: {e}" if what else str(e)) from e


# ------------------------------------------------------------------------------ option types
def _basis(s: str):
    if s == "auto":
        return s
    try:
        v = int(s)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer or 'auto', got {s!r}")
    return v


def _nonneg_int(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {s!r}")
    return v


def _pos_int(s: str) -> int:
    v = _nonneg_int(s) if s.strip().lstrip("-").isdigit() else -1
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {s!r}")
    return v


def _threads_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--threads",
        type=_pos_int,
        default=None,
        metavar="N",
        help="torch CPU threads (default: torch's; 1 is fastest for one small problem)",
    )


def _model_options(p: argparse.ArgumentParser) -> None:
    """``--urdf``, ``--device``, ``--threads`` of the commands that apply a model to data."""
    p.add_argument("--urdf", metavar="FILE", help="URDF to use instead of the one the model holds")
    p.add_argument("--device", default=None, help="torch device, e.g. cuda (default: cpu)")
    _threads_option(p)


def _first(model):
    """The model itself, or an ensemble's first member (its sizes and algorithm)."""
    return model.members[0] if hasattr(model, "members") else model


def _set_threads(args) -> None:
    if getattr(args, "threads", None) is not None:
        import torch

        torch.set_num_threads(args.threads)


def _names(s: str) -> list[str]:
    names = [n.strip() for n in s.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"expected comma-separated names, got {s!r}")
    return names


def _device(name: str | None):
    """``torch.device`` of ``--device``, checked to exist here (None: the CPU)."""
    if name is None:
        return None
    import torch

    try:
        dev = torch.device(name)
    except RuntimeError as e:
        raise CLIError(f"--device {name!r}: {e}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise CLIError(f"--device {name}: CUDA is not available on this machine")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise CLIError(f"--device {name}: MPS is not available on this machine")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise CLIError(f"--device {name}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    return dev


def _g(v: float) -> str:
    return f"{v:.4g}"


# ------------------------------------------------------------------------------ features
def jacobian_features(urdf, links: list[str], joints: list[str] | None = None, rows=None, device=None):
    """``(features, spec)``: a :class:`~torch_constraints.features.JacobianRows` of ``links`` at
    ``q = x`` and the sidecar's description of it (the URDF's path, links, joints, rows)."""
    from .features import JacobianRows

    urdf = Path(urdf).resolve()
    with _user_errors(f"--urdf {urdf}"):
        features = JacobianRows(urdf, links, joints=joints, rows=rows, device=device)
    spec = {
        "kind": "jacobian",
        "urdf": os.fspath(urdf),
        "links": features.links,
        "joints": features.joints,
        "rows": features.rows,
        "row_names": features.row_names,
    }
    return features, spec


def _check_joint_data(spec: dict, P: int, Q: int, what: str) -> None:
    D = len(spec["joints"])
    if P != D or Q != D:
        raise CLIError(
            f"{what} has P={P} state and Q={Q} action columns, but --features jacobian needs the "
            f"D={D} joints {spec['joints']} of the URDF as both (x = q, u = qdot); choose them with --joints"
        )


def _sidecar(model_path: Path) -> Path:
    return model_path.with_name(model_path.name + ".json")


# ------------------------------------------------------------------------------ fit
def cmd_fit(args) -> int:
    """Learn a model from a recording and save it (and its sidecar ``MODEL.json``)."""
    from . import api, io

    _set_threads(args)
    out = Path(args.out)
    ensemble = args.members > 1
    if ensemble and out.is_file():
        raise CLIError(
            f"--out {out} is a file; --members {args.members} writes a folder, e.g. {out.with_suffix('')}"
        )
    if not ensemble and out.is_dir():
        raise CLIError(f"--out {out} is a folder; give a file name, e.g. {out / 'model.pt'}")
    if not out.parent.is_dir():
        raise CLIError(f"--out {out}: folder {out.parent} does not exist")
    if args.features != "jacobian" and (args.urdf or args.link or args.joints):
        raise CLIError("--urdf, --link and --joints need --features jacobian")
    if args.features == "jacobian" and not (args.urdf and args.link):
        raise CLIError("--features jacobian needs --urdf FILE and --link NAME")
    device = _device(args.device)
    with _user_errors():
        rec = io.read_recording(args.data, x_cols=args.x_cols, u_cols=args.u_cols, group_col=args.group_col)
    Np, P = rec.X.shape
    Q = rec.U.shape[1]
    features, spec = None, None
    if args.features == "jacobian":
        features, spec = jacobian_features(args.urdf, args.link, args.joints, device=device)
        _check_joint_data(spec, P, Q, str(args.data))
    ng = "" if rec.groups is None else f", {len(set(rec.groups.tolist()))} groups"
    print(f"data {args.data}: {Np} points, P={P} state and Q={Q} action columns{ng}")
    if rec.ignored:
        shown = ", ".join(rec.ignored[:8]) + (
            f", … ({len(rec.ignored)} in all)" if len(rec.ignored) > 8 else ""
        )
        print(f"note: column(s) not read: {shown}")
    if spec is not None:
        print(f"candidate rows (Algorithm 1): {', '.join(spec['row_names'])}")
    options = dict(
        ns_basis=args.ns_basis,
        constraint_basis=args.constraint_basis,
        centres=args.centres,
        max_rank=args.max_rank,
        seed=args.seed,
        refine=args.refine,
        method=args.method,
        row_model=args.row_model,
        policy=None if args.policy == "none" else args.policy,
    )
    run = dict(
        features=features,
        groups=rec.groups,
        device=device,
        log_dir=args.log_dir,
        run_name=args.run_name,
        progress=not args.quiet,
    )
    t0 = time.perf_counter()
    if ensemble:
        return _fit_ensemble(args, rec, options, run, out, t0)
    with _user_errors():
        model = api.learn_constraints(rec.X, rec.U, **run, **options)
    seconds = time.perf_counter() - t0
    try:
        digest = model.save(out)
        meta = {
            "format": SIDECAR_FORMAT,
            "version": 2,
            "model_sha256": digest,
            "data": os.fspath(Path(args.data).resolve()),
            "features": spec,
            "options": options,
            "rank": model.rank,
            "algorithm": model.algorithm,
            "seconds": seconds,
            "run_dir": model.run_dir,
        }
        text = (json.dumps(meta, indent=2) + "\n").encode()
        atomic_write(_sidecar(out), lambda f: f.write(text))  # after the model: tied by its digest
    except OSError as e:
        raise CLIError(f"cannot write the model to {out}: {e}") from e
    cfg = model.config
    print(
        f"rank {model.rank} (Algorithm {model.algorithm}; ns_basis={cfg['ns_basis']}, "
        f"constraint_basis={cfg['constraint_basis']}) in {seconds:.2f} s"
    )
    curve = [f"{s}: {_g(v / Np)}" for s, v in enumerate(model.eq10.tolist()) if math.isfinite(v)]
    print(
        f"eq. (10) on the training data after 0, 1, ... rows ({EQ10_UNIT}; the last is full "
        f"rank): {'  '.join(curve)}"
    )
    print(f"saved {out} (and {_sidecar(out).name})")
    if model.run_dir is not None:
        print(f"tensorboard run {model.run_dir}: view with  tensorboard --logdir {args.log_dir}")
    return 0


def _fit_ensemble(args, rec, options: dict, run: dict, out: Path, t0: float) -> int:
    """``fit --members K``: a seed ensemble (:func:`~torch_constraints.learn_ensemble`) saved as
    the folder ``out`` (every member file holds its candidate rows: no sidecar)."""
    from .ensemble import learn_ensemble

    seed = options.pop("seed")
    seeds = list(range(seed, seed + args.members))
    with _user_errors():
        ens = learn_ensemble(rec.X, rec.U, seeds=seeds, **run, **options)
    seconds = time.perf_counter() - t0
    try:
        ens.save(out)
    except OSError as e:
        raise CLIError(f"cannot write the ensemble to {out}: {e}") from e
    ranks = [m.rank for m in ens.members]
    print(
        f"ensemble of {len(ranks)} fits (seeds {seeds[0]}..{seeds[-1]}): rank {ens.rank} "
        f"(member ranks {ranks}; {len(ens.used)} of rank {ens.rank} averaged) in {seconds:.2f} s"
    )
    print(f"saved {out}/ (ensemble.json and {len(ranks)} member files)")
    if args.log_dir is not None:
        print(f"tensorboard runs, one per member: view with  tensorboard --logdir {args.log_dir}")
    return 0


# ------------------------------------------------------------------------------ predict
def cmd_predict(args) -> int:
    """Per state of DATA: ``N~`` (eq. 3), ``A~`` and ``u~_ns`` (eq. 6), written to ``--out``."""
    import numpy as np

    from . import io

    _set_threads(args)
    out = Path(args.out)
    kind = out.suffix.lower()
    if kind not in (".npz", ".csv"):
        raise CLIError(f"--out {out}: give a .npz or .csv file name")
    if not out.parent.is_dir():
        raise CLIError(f"--out {out}: folder {out.parent} does not exist")
    device = _device(args.device)
    model, _ = _load_model(Path(args.model), device, args.urdf)
    if getattr(model, "batched", False):
        raise CLIError(f"{args.model} is a batched model (B={model.batch_size}); predict takes one problem")
    with _user_errors():
        rec = io.read_recording(args.data)
    P = _first(model).state_dim
    if rec.X.shape[1] != P:
        raise CLIError(f"{args.data} has P={rec.X.shape[1]} state columns, but the model takes P={P}")
    import torch

    X = torch.as_tensor(rec.X, dtype=model.dtype, device=model.device)
    arrays = {"X": X, "N": model.projection(X), "A": model.constraint(X)}
    if _has_ns(model):
        arrays["u_ns"] = model.null_space_component(X)
    arrays = {k: np.asarray(v.detach().cpu().numpy(), dtype=np.float64) for k, v in arrays.items()}
    if kind == ".npz":
        atomic_write(out, lambda f: np.savez(f, **arrays))
    else:
        text = _prediction_csv(arrays)
        atomic_write(out, lambda f: f.write(text.encode()))
    n, S, Q = arrays["A"].shape
    print(f"wrote {out}: {n} states, N~ ({Q}x{Q}), A~ ({S}x{Q}){', u~_ns' if 'u_ns' in arrays else ''}")
    return 0


def _has_ns(model) -> bool:
    members = getattr(model, "used", None)
    if members is not None:
        return all(m.null_space_model is not None for m in members)
    return model.null_space_model is not None


def _prediction_csv(arrays: dict) -> str:
    import numpy as np

    cols, blocks = [], []
    for key, name in (("X", "x{}"), ("N", "N{}_{}"), ("A", "A{}_{}"), ("u_ns", "u_ns{}")):
        if key not in arrays:
            continue
        a = arrays[key]
        idx = np.ndindex(*a.shape[1:])
        cols += [name.format(*i) for i in idx]
        blocks.append(a.reshape(a.shape[0], -1))
    table = np.concatenate(blocks, 1)
    lines = [",".join(cols)] + [",".join(repr(v) for v in row) for row in table.tolist()]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------ inspect
def cmd_inspect(args) -> int:
    """The model in words (:meth:`LearnedConstraints.summary`)."""
    model, _ = _load_model(Path(args.model), None, args.urdf)
    if model.batched:
        raise CLIError(f"{args.model} is a batched model (B={model.batch_size}); inspect takes one problem")
    head = ""
    if hasattr(model, "members"):  # an ensemble: its rank, then each member in words
        ranks = [m.rank for m in model.members]
        head = f"ensemble of {len(ranks)} fits: rank {model.rank} (member ranks {ranks})\n"
        model = model.members[0]
        head += "member 0:\n"
    x = None
    if args.at is not None:
        try:
            x = [float(v) for v in args.at.split(",")]
        except ValueError:
            raise CLIError(f"--at {args.at}: give the state as numbers separated by commas") from None
        if len(x) != model.config["state_dim"]:
            raise CLIError(f"--at has {len(x)} values; the model takes P={model.config['state_dim']}")
    print(head + model.summary(x))
    return 0


# ------------------------------------------------------------------------------ evaluate
def _load_model(path: Path, device, urdf_override: str | None):
    from .features import JacobianRows
    from .fileformat import load_checked

    if path.is_dir():  # an ensemble folder (fit --members K)
        from .ensemble import load_ensemble

        try:
            ens = load_ensemble(path, device)
        except (ValueError, FileNotFoundError) as e:
            raise CLIError(str(e)) from None
        first = ens.members[0]
        spec = first.features.spec() if isinstance(first.features, JacobianRows) else None
        return ens, spec
    side = _sidecar(path)
    spec, digest = None, None
    if side.is_file():
        try:
            meta = json.loads(side.read_text())
            if meta.get("format") == SIDECAR_FORMAT:
                spec, digest = meta["features"], meta.get("model_sha256")  # version 1: no digest
        except (ValueError, KeyError, TypeError, AttributeError) as e:
            raise CLIError(f"{side}: not a readable model sidecar ({type(e).__name__}: {e})") from None
    try:  # Alg. 2, or Alg. 1 with its JacobianRows stored in the model file
        model, _ = load_checked(path, device, None, digest)
        if isinstance(model.features, JacobianRows):
            if urdf_override:
                with _user_errors(f"--urdf {urdf_override}"):
                    feats = JacobianRows.from_spec(model.features.spec(), device, urdf_override)
                model, _ = load_checked(path, device, feats, digest)
            return model, model.features.spec()
        return model, spec
    except ValueError as e:
        if "not the model file that was saved" in str(e):
            raise CLIError(
                f"{side.name} belongs to another fit than {path} (an interrupted or mixed-up "
                f"write): fit again, or delete {side.name} if {path} needs no --features"
            ) from None
        if "pass its features=" not in str(e):
            raise CLIError(str(e)) from None
    except FileNotFoundError as e:
        raise CLIError(str(e)) from None
    # an Algorithm 1 model of an earlier version: its features are described in the sidecar
    if spec is None:
        raise CLIError(
            f"{path} was learnt with --features (Algorithm 1); its features are described in "
            f"{side.name}, which is missing"
        )
    if spec.get("kind") != "jacobian":
        raise CLIError(f"{side}: unknown features {spec.get('kind')!r}")
    urdf = urdf_override or spec["urdf"]
    if not Path(urdf).is_file():
        raise CLIError(f"{side} names the URDF {urdf}, which is missing: pass --urdf FILE")
    features, _ = jacobian_features(urdf, spec["links"], spec["joints"], spec["rows"], device=device)
    try:
        return load_checked(path, device, features, digest)[0], spec
    except ValueError as e:
        raise CLIError(str(e)) from None


def cmd_evaluate(args) -> int:
    """Rank, eq. (10) and, with ground truth in DATA, NPPE/NPOE/NNCE (eq. 14-16)."""

    from . import io
    from .evaluation import evaluate

    _set_threads(args)
    device = _device(args.device)
    model, spec = _load_model(Path(args.model), device, args.urdf)
    if model.batched:
        raise CLIError(f"{args.model} is a batched model (B={model.batch_size}); evaluate takes one problem")
    with _user_errors():
        rec = io.read_recording(args.data)
    first = _first(model)
    P, Q = first.config["state_dim"], first.config["action_dim"]
    if rec.X.shape[1] != P or rec.U.shape[1] != Q:
        raise CLIError(
            f"{args.data} has P={rec.X.shape[1]} state and Q={rec.U.shape[1]} action columns, but the "
            f"model {args.model} was trained on P={P} and Q={Q}"
        )
    truth = dict(rec.truth)
    if ("N" in truth) != ("pi" in truth):
        for k in ("N", "pi"):  # NPPE needs both; reported as absent below
            truth.pop(k, None)
    with _user_errors():
        res = evaluate(model, rec.X, rec.U, **truth)
    e10 = res.get("eq10")  # truth-free: eq. (10) with the model's own u~_ns
    metrics = {k: float(res[k]) for k, _, _ in METRICS if k in res}
    for k in ("NUPE", "NCPE"):  # a model with a learnt policy (fit --policy), truth N and pi
        if k in res:
            metrics[k] = float(res[k])
    missing = {k: [a for a in need if a not in rec.truth] for k, _, need in METRICS if k not in res}
    if "NNCE" in missing and not missing["NNCE"]:
        missing.pop("NNCE")  # u_ns present: a model without step 1 (no u~_ns) has no NNCE
    out = {
        "model": os.fspath(args.model),
        "data": os.fspath(args.data),
        "points": int(rec.X.shape[0]),
        "rank": int(res["rank"]),
        "algorithm": first.algorithm,
        "members": len(model.members) if first is not model else None,
        "eq10": None if e10 is None else float(e10),
        "metrics": metrics,
        "missing_truth": missing,
    }
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    alg = "Algorithm 1, rows " + ", ".join(spec["row_names"]) if spec else f"Algorithm {first.algorithm}"
    if out["members"]:
        alg += f"; an ensemble of {out['members']}"
    print(f"model {args.model}: rank {out['rank']} ({alg}), P={P}, Q={Q}")
    print(f"data {args.data}: {out['points']} points")
    if e10 is not None:
        print(f"  eq. (10) with the model's u~_ns ({EQ10_UNIT}): {_g(out['eq10'])}")
    for k, eq, *_ in (*METRICS, ("NUPE", "policy"), ("NCPE", "policy")):
        if k in metrics:
            print(f"  {k} ({eq}): {_g(metrics[k])}")
    for k, absent in missing.items():
        print(f"  {k}: no ground truth in {Path(args.data).name} (absent: {', '.join(absent)})")
    if missing and Path(args.data).suffix.lower() == ".csv":
        print("  (a .csv holds no ground truth; store N, pi, u_ns, u_ts arrays in an .npz for the metrics)")
    return 0


# ------------------------------------------------------------------------------ parser
def build_parser() -> argparse.ArgumentParser:
    fmt = _Help
    p = _Parser(
        prog=PROG,
        description="Learn task constraints in the operational space formulation "
        "(Lin, Ray & Howard, ICRA 2017) from recorded states and actions.",
        epilog="examples:\n"
        "  torch-constraints fit demo.csv --out model.pt --log-dir runs\n"
        "  torch-constraints fit arm.npz --out arm.pt --features jacobian \\\n"
        "      --urdf urdf/planar_3link.urdf --link end_effector\n"
        "  torch-constraints evaluate model.pt test.npz\n"
        "Run 'torch-constraints COMMAND --help' for a command's options.",
        formatter_class=_RawHelp,
    )
    from . import __version__

    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)

    f = sub.add_parser(
        "fit",
        help="learn a constraint model from a recording",
        description="Learn u~_ns (eq. 6), the rows of A~ (Alg. 2, or Alg. 1 with --features) and "
        "the rank (eq. 10) from DATA; save the model to MODEL and a sidecar MODEL.json.",
        formatter_class=fmt,
    )
    f.add_argument(
        "data", metavar="DATA", help=".npz (arrays X, U, optional groups) or .csv (x0.., u0.., group)"
    )
    f.add_argument("--out", "-o", required=True, metavar="MODEL", help="model file to write (e.g. model.pt)")
    f.add_argument(
        "--x-cols",
        metavar="COLS",
        default=None,
        help="CSV state columns, e.g. q0:q6 or a,b,c (default: x0, x1, …)",
    )
    f.add_argument("--u-cols", metavar="COLS", default=None, help="CSV action columns (default: u0, u1, …)")
    f.add_argument(
        "--group-col", metavar="NAME", default=None, help="CSV column of group labels (default: group)"
    )
    f.add_argument(
        "--features",
        choices=("none", "jacobian"),
        default="none",
        help="none: RBF rows (Algorithm 2); jacobian: select rows of the URDF Jacobian (Algorithm 1)",
    )
    f.add_argument("--urdf", metavar="FILE", help="URDF of the robot (--features jacobian)")
    f.add_argument(
        "--link",
        type=_names,
        metavar="NAME[,NAME]",
        help="link(s) whose geometric Jacobian rows are the candidates (--features jacobian)",
    )
    f.add_argument(
        "--joints",
        type=_names,
        metavar="J1,J2,..",
        help="the joints forming x = q (default: all actuated joints of the URDF, in order)",
    )
    f.add_argument("--ns-basis", type=_basis, default=16, metavar="M", help="RBFs of u~_ns, or 'auto'")
    f.add_argument(
        "--constraint-basis", type=_basis, default=16, metavar="M", help="RBFs of the rows, or 'auto'"
    )
    f.add_argument("--centres", choices=CENTRES, default="auto", help="RBF centres")
    f.add_argument("--max-rank", type=_nonneg_int, default=None, metavar="S", help="most rows (default Q)")
    f.add_argument(
        "--refine",
        choices=REFINES,
        default="none",
        help="'eq10': refit constant constraints by eq. (10) jointly over u~_ns and A~ (closed form)",
    )
    f.add_argument(
        "--method",
        choices=METHODS,
        default="joint",
        help="'joint' (default): constant constraints of any null-space dimension in closed form "
        "(u~_ns, rows, rank); 'paper': the paper's steps as written (needed by --refine eq10)",
    )
    f.add_argument(
        "--row-model",
        choices=ROW_MODELS,
        default="auto",
        help="rows: 'auto' (constant or state-dependent, by held-out eq. 10), 'constant' or 'rbf'",
    )
    f.add_argument(
        "--members",
        type=_pos_int,
        default=1,
        metavar="K",
        help="K > 1: a seed ensemble of K fits (seeds SEED..SEED+K-1) saved as the folder MODEL",
    )
    f.add_argument("--seed", type=int, default=0, help="seed of every random choice")
    f.add_argument("--device", default=None, help="torch device, e.g. cuda (default: cpu)")
    _threads_option(f)
    f.add_argument("--log-dir", metavar="DIR", help="write a tensorboard run to DIR/RUN")
    f.add_argument("--run-name", metavar="NAME", help="the run's folder name (default: time stamp)")
    f.add_argument("--quiet", "-q", action="store_true", help="no progress bars")
    f.add_argument(
        "--policy",
        choices=("none", "rbf", "mlp"),
        default="none",
        help="also learn the null-space policy pi~ (min sum ||u~_ns - N~ pi~||^2), stored in MODEL",
    )
    f.set_defaults(func=cmd_fit)

    e = sub.add_parser(
        "evaluate",
        help="evaluate a model on a recording",
        description="Print the model's rank, eq. (10) on DATA with the model's own u~_ns and, where "
        "DATA (.npz) holds ground truth N, pi, u_ns (u_ts), NPPE (eq. 14), NPOE (eq. 15), NNCE (eq. 16).",
        formatter_class=fmt,
    )
    e.add_argument("model", metavar="MODEL", help="a model written by 'fit'")
    e.add_argument("data", metavar="DATA", help=".npz or .csv recording with the model's P and Q")
    e.add_argument("--json", action="store_true", help="print the results as JSON")
    _model_options(e)
    e.set_defaults(func=cmd_evaluate)

    r = sub.add_parser(
        "predict",
        help="write a model's N~, A~ and u~_ns at the states of a recording",
        description="Write, per state of DATA, the learnt projection N~ (eq. 3), rows A~ and "
        "u~_ns (eq. 6) to OUT: .npz (arrays X, N (n, Q, Q), A (n, S, Q), u_ns (n, Q)) or .csv "
        "(columns x*, N{i}_{j}, A{s}_{j}, u_ns{j}).",
        formatter_class=fmt,
    )
    r.add_argument("model", metavar="MODEL", help="a model (or ensemble folder) written by 'fit'")
    r.add_argument("data", metavar="DATA", help=".npz or .csv recording (its states are used)")
    r.add_argument("--out", "-o", required=True, metavar="OUT", help="file to write: .npz or .csv")
    _model_options(r)
    r.set_defaults(func=cmd_predict)

    i = sub.add_parser(
        "inspect",
        help="describe a model",
        description="Print the model's rank, options, eq. (10) per rank and its learnt rows at one "
        "state (Algorithm 1: the dominant candidate row of each row, e.g. rows ≈ (v_x, v_z)).",
        formatter_class=fmt,
    )
    i.add_argument("model", metavar="MODEL", help="a model written by 'fit' (or LearnedConstraints.save)")
    i.add_argument(
        "--at",
        metavar="X0,X1,...",
        default=None,
        help="the state for the rows (default: the mean RBF centre)",
    )
    i.add_argument("--urdf", metavar="FILE", help="URDF to use instead of the one the model holds")
    i.set_defaults(func=cmd_inspect)

    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``torch-constraints``; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except CLIError as e:
        if os.environ.get("TORCH_CONSTRAINTS_DEBUG"):
            raise
        print(f"{PROG}: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
