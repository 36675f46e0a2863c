"""Checkpoint and restart of a :class:`~hybrid.coupling.CoupledModel` (also the
:class:`~hybrid.distributed_coupling.DistributedCoupledModel`, same layout), an
:class:`~continuum.solver.ExplicitSolid` or a :class:`~discrete.simulation.Simulation` (issue 12).

One HDF5 file per checkpoint (h5py), holding the model's ``state()`` (every layer exports its
own: FE nodal and cell arrays keyed by the mesh's input numbering, the MCA automaton and pair
arrays, contact lists, interactions, the coupling's band and exchange state, ledgers and
receiver records) as one dataset per key, ``extra`` under the group ``extra``, and the
attributes ``format_version``, ``step``, ``time``, ``ranks``, ``package_version``, ``kind``,
``complete`` (set last: a file without it is refused) plus the model's signature (``signature/*``: node, cell and automata counts, dt, ...) checked
on reading. The state is gathered to rank 0, which writes the file serially to a temporary
name in the target directory, flushes and fsyncs it, then ``os.replace``-s it onto the target:
a crash during the write leaves the previous checkpoint (and any file of the target name)
intact; a stale temporary ``.<name>.<pid>.tmp`` may remain and is never read.

Restart: build the model exactly as for the first run (same study, any rank count), call
:func:`read_checkpoint`, continue stepping::

    ck = Checkpointer(model, "out/checkpoints", every=1000)
    model.run(t_end, energy_every=10, callback=ck, callback_every=ck.every)
    ...
    model = build_the_same_model()
    extra = read_checkpoint(model, latest_checkpoint("out/checkpoints"))
    model.run(t_end, energy_every=10)

On the same rank count the continued run is bitwise the uninterrupted one. On another rank
count it carries the round-off of the other partition, as two uninterrupted runs on 1 and 2
ranks do (tests/test_checkpoint.py: <= 9e-13 relative after 80 coupled steps); thresholds such as
bond breaks can turn that round-off into O(1) differences later. Monitors outside the model
(e.g. discrete.contact_output.InterfaceMonitor) are not part of the state.
"""
from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path

import numpy as np

FORMAT_VERSION = 1
TEMP_SUFFIX = ".tmp"
DT_RTOL = 1e-12
"""Relative tolerance of the time steps (and other real numbers) of the signature: the stable step
is a minimum over the cells, whose round-off depends on the partition (a few ulp between 1 and 2
ranks). The restarted model keeps its own dt."""


class CheckpointError(ValueError):
    """A checkpoint that cannot be read into this model (format, or a model built differently)."""


def package_version() -> str:
    """Version of the hybrid-mca package (installed metadata, else pyproject.toml)."""
    try:
        from importlib.metadata import version
        return version("hybrid-mca")
    except Exception:
        pass
    try:
        import tomllib
        with open(Path(__file__).resolve().parents[1] / "pyproject.toml", "rb") as fh:
            return str(tomllib.load(fh)["project"]["version"])
    except Exception:
        return "unknown"


def _kind(model) -> str:
    from continuum.solver import ExplicitSolid
    from discrete.simulation import Simulation
    from hybrid.coupling import CoupledModel
    for name, cls in (("coupled", CoupledModel), ("solid", ExplicitSolid), ("mca", Simulation)):
        if isinstance(model, cls):
            return name
    raise TypeError(f"checkpoint: model is {type(model).__name__}, expected CoupledModel, ExplicitSolid or Simulation")


def _comm(model):
    kind = _kind(model)
    if kind == "mca":
        return None
    return model.comm


def _solid_signature(solid) -> dict:
    from mpi4py import MPI
    comm = solid.comm
    rec = solid.receiver_points if solid.receiver_points is not None else np.zeros((0, 2))
    return {"fe_nodes": comm.allreduce(solid.n_owned_nodes, MPI.SUM),
            "fe_cells": comm.allreduce(solid.n_owned_cells, MPI.SUM), "fe_element": solid.element,
            "fe_dt": float(solid.dt), "fe_spring_drives": len(solid.drives), "fe_receivers": len(rec),
            "fe_ledger_columns": ",".join(solid.ledger.columns)}


def _mca_signature(sim) -> dict:
    """Counts of the whole MCA: a distributed one (``discrete.distributed.DistributedSimulation``)
    holds only its rank's automata, so its counts come from the packing."""
    from discrete.distributed import DistributedSimulation
    if isinstance(sim, DistributedSimulation):
        n, bodies = sim.n_total, np.unique(sim.packing.body)
    else:
        n, bodies = len(sim.aut), np.unique(sim.aut.body)
    return {"automata": n, "mca_dt": float(sim.dt), "mca_bodies": int(len(bodies)),
            "mca_interactions": ",".join(type(it).__name__ for it in sim.interactions) or "none",
            "mca_periodic_x": float(sim.packing.period_x)}


def model_signature(model) -> dict:
    """Collective: what a checkpoint must match (counts, element, time steps, interactions), equal on
    every rank."""
    kind = _kind(model)
    if kind == "mca":
        return {"kind": kind, **_mca_signature(model)}
    if kind == "solid":
        return {"kind": kind, **_solid_signature(model)}
    sig = {"kind": kind, **_solid_signature(model.solid)}
    mca = _mca_signature(model.mca) if model.mca is not None else None
    sig.update(model.comm.bcast(mca, root=model.root))
    rec = model.receiver_points
    sig.update(dt=float(model.dt), substeps=int(model.substeps), subcycling=model.subcycling,
               interface_slots=int(model.map.n_slots), receivers=0 if rec is None else len(rec))
    return sig


def _differences(found: dict, expected: dict) -> list[str]:
    out = []
    for key, want in expected.items():
        if key not in found:
            out.append(f"{key}: not in the checkpoint (model has {want!r})")
            continue
        have = found[key]
        if isinstance(want, float):
            same = abs(float(have) - want) <= DT_RTOL * abs(want)
        elif isinstance(want, int):
            same = int(have) == want
        else:
            same = str(have) == str(want)
        if not same:
            out.append(f"{key}: checkpoint {have!r}, model {want!r}")
    return out


def _attr(value):
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _json_value(value):
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} {value!r} is not JSON serialisable")


COMPRESSIONS = (None, "gzip", "lzf")


def _write_file(tmp: Path, state: dict, attrs: dict, signature: dict, extra: dict | None,
                compression: str | None = None) -> None:
    import h5py
    with h5py.File(tmp, "w") as f:
        for key, value in attrs.items():
            f.attrs[key] = value
        for key, value in signature.items():
            f.attrs[f"signature/{key}"] = value
        for key, value in state.items():
            value = np.asarray(value)
            packed = {"compression": compression, "shuffle": True} if compression and value.size > 1024 else {}
            f.create_dataset(key, data=value, **packed)
        g = f.create_group("extra")
        plain = {}
        for key, value in (extra or {}).items():
            if isinstance(value, np.ndarray):
                g.create_dataset(str(key), data=value)
            else:
                plain[str(key)] = value
        g.attrs["json"] = json.dumps(plain, default=_json_value)
        f.attrs["complete"] = 1
        f.flush()
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def temporary_name(path: Path) -> Path:
    """The temporary file a checkpoint is written to before it is renamed onto ``path``."""
    return path.with_name(f".{path.name}.{os.getpid()}{TEMP_SUFFIX}")


def write_checkpoint(model, path, extra: dict | None = None, *, compression: str | None = None) -> Path:
    """Collective: write the complete state of ``model`` to ``path`` (HDF5), atomically (temporary
    file in the same directory, fsync, ``os.replace``). ``extra``: user data returned by
    :func:`read_checkpoint` (arrays stored as datasets, other values JSON-encoded). ``compression``:
    None (default), ``"lzf"`` or ``"gzip"`` (byte shuffle; the bench state shrinks 2.5x, the write
    takes 10-20x longer). Returns ``path``."""
    if compression not in COMPRESSIONS:
        raise ValueError(f"write_checkpoint: compression {compression!r} must be one of {COMPRESSIONS}")
    path = Path(path)
    kind = _kind(model)
    comm = _comm(model)
    rank = 0 if comm is None else comm.rank
    signature = model_signature(model)
    problem = None
    try:
        state = model.state()
    except (TypeError, ValueError) as err:
        state, problem = None, f"{type(err).__name__}: {err}"
    if rank == 0 and problem is None:
        step, t = _clock(model)
        attrs = {"format_version": FORMAT_VERSION, "step": step, "time": t,
                 "ranks": 1 if comm is None else comm.size, "package_version": package_version(), "kind": kind,
                 "written": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        tmp = temporary_name(path)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            try:
                json.dumps({k: v for k, v in (extra or {}).items() if not isinstance(v, np.ndarray)}, default=_json_value)
            except TypeError as err:
                raise CheckpointError(f"write_checkpoint: extra must hold arrays or JSON values: {err}") from None
            _write_file(tmp, state, attrs, signature, extra, compression)
            os.replace(tmp, path)
            _fsync_dir(path.parent)
        except Exception as err:  # every rank raises, not only the writer
            problem = f"{type(err).__name__}: {err}"
            if tmp.exists():
                tmp.unlink()
    if comm is not None:
        problem = comm.bcast(problem, root=0)
    if problem:
        raise CheckpointError(f"write_checkpoint({path}): {problem}")
    return path


def _clock(model) -> tuple[int, float]:
    if _kind(model) == "mca":
        return int(model.step_count), float(model.time)
    return int(model.step_count), float(model.t)


def read_checkpoint(model, path) -> dict:
    """Collective: restore the state written by :func:`write_checkpoint` into ``model``, which must
    be built identically (any rank count); returns ``extra``. :class:`CheckpointError` naming what
    differs (node, cell or automata count, dt, sub-steps, interactions, ...) or what is wrong with
    the file."""
    path = Path(path)
    comm = _comm(model)
    rank = 0 if comm is None else comm.rank
    signature = model_signature(model)
    state, extra, problem = None, None, None
    if rank == 0:
        try:
            state, extra, found = _read_file(path)
            if found.get("complete") != 1:
                raise CheckpointError("incomplete file (its write did not finish)")
            if int(found.get("format_version", -1)) != FORMAT_VERSION:
                raise CheckpointError(f"format version {found.get('format_version')!r}, this code reads "
                                      f"{FORMAT_VERSION}")
            diff = _differences({k[10:]: v for k, v in found.items() if k.startswith("signature/")}, signature)
            if diff:
                raise CheckpointError("the model is not built as the one checkpointed: " + "; ".join(diff))
        except CheckpointError as err:
            problem = str(err)
        except (OSError, KeyError) as err:
            problem = f"cannot read the checkpoint: {type(err).__name__}: {err}"
    if comm is not None:
        problem = comm.bcast(problem, root=0)
    if problem:
        raise CheckpointError(f"read_checkpoint({path}): {problem}")
    try:
        model.load_state(state)
    except (ValueError, KeyError) as err:
        raise CheckpointError(f"read_checkpoint({path}): {err}") from None
    if comm is not None:
        extra = comm.bcast(extra, root=0)
    return extra


def _read_file(path: Path) -> tuple[dict, dict, dict]:
    import h5py
    state: dict = {}
    extra: dict = {}
    with h5py.File(path, "r") as f:
        attrs = {k: _attr(v) for k, v in f.attrs.items()}
        if attrs.get("complete") != 1:
            return state, extra, attrs

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                if name.startswith("extra/"):
                    extra[name[6:]] = obj[()]
                else:
                    state[name] = obj[()]
        f.visititems(visit)
        extra.update(json.loads(_attr(f["extra"].attrs["json"])))
    return state, extra, attrs


def checkpoint_info(path) -> dict:
    """The attributes of a checkpoint file (format version, step, time, ranks, package version,
    kind, signature/*), without reading the state."""
    import h5py
    with h5py.File(Path(path), "r") as f:
        return {k: _attr(v) for k, v in f.attrs.items()}


_NAME = re.compile(r"^(?P<prefix>.+)_(?P<step>\d+)\.h5$")


def list_checkpoints(directory, prefix: str = "checkpoint") -> list[Path]:
    """Checkpoints ``<prefix>_<step>.h5`` in ``directory``, by step (temporary files excluded)."""
    found = []
    for p in Path(directory).glob(f"{prefix}_*.h5"):
        m = _NAME.match(p.name)
        if m and m["prefix"] == prefix:
            found.append((int(m["step"]), p))
    return [p for _, p in sorted(found)]


def latest_checkpoint(directory, prefix: str = "checkpoint") -> Path | None:
    """The checkpoint of the highest step in ``directory`` (None if there is none)."""
    found = list_checkpoints(directory, prefix)
    return found[-1] if found else None


class Checkpointer:
    """Callback writing ``<directory>/<prefix>_<step>.h5`` every ``every`` steps of ``model``, keeping
    the newest ``keep`` files (None: all): ``model.run(t, callback=ck, callback_every=ck.every)``
    (also ``Simulation.run(n, every=ck.every, callback=ck)``). ``extra`` (a dict or a function of the
    model returning one) goes into each file. Collective under MPI."""

    def __init__(self, model, directory, every: int, *, keep: int | None = 2, prefix: str = "checkpoint",
                 extra=None, compression: str | None = None):
        if not (isinstance(every, int) and not isinstance(every, bool) and every >= 1):
            raise ValueError(f"Checkpointer: every = {every!r} must be an integer >= 1 (steps)")
        if keep is not None and not (isinstance(keep, int) and keep >= 1):
            raise ValueError(f"Checkpointer: keep = {keep!r} must be None or an integer >= 1")
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", prefix):
            raise ValueError(f"Checkpointer: prefix {prefix!r} must be a plain file name stem")
        _kind(model)
        self.model, self.directory, self.every, self.keep, self.prefix = model, Path(directory), every, keep, prefix
        if compression not in COMPRESSIONS:
            raise ValueError(f"Checkpointer: compression {compression!r} must be one of {COMPRESSIONS}")
        self.extra, self.compression = extra, compression
        self.written: list[Path] = []

    def path(self, step: int) -> Path:
        return self.directory / f"{self.prefix}_{step:09d}.h5"

    def __call__(self, model=None) -> Path | None:
        step, _ = _clock(self.model)
        if step % self.every:
            return None
        extra = self.extra(self.model) if callable(self.extra) else self.extra
        path = write_checkpoint(self.model, self.path(step), extra, compression=self.compression)
        self.written.append(path)
        comm = _comm(self.model)
        if self.keep is not None and (comm is None or comm.rank == 0):
            for old in list_checkpoints(self.directory, self.prefix)[:-self.keep]:
                old.unlink(missing_ok=True)
        return path


def checkpoint_bench(n_automata: int, steps: int = 5, directory=None, compression: str | None = None) -> dict:
    """Write and read time and file size of a checkpoint of the MCA bench packing
    (discrete/bench.py) of about ``n_automata`` automata after ``steps`` steps, and the same per
    million automata (linear extrapolation: the state is a fixed number of arrays per automaton and
    per pair). Read time excludes building the model; ``directory`` (default the system's temporary
    directory) decides the file system measured (the write includes its fsync)."""
    import tempfile
    import h5py  # noqa: F401 (imported before the clock starts)
    from discrete.bench import build_problem
    sim = build_problem(n_automata)
    for _ in range(steps):
        sim.step()
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        path = Path(tmp) / "bench.h5"
        t0 = time.perf_counter()
        write_checkpoint(sim, path, compression=compression)
        t_write = time.perf_counter() - t0
        size = path.stat().st_size
        fresh = build_problem(n_automata)
        t0 = time.perf_counter()
        read_checkpoint(fresh, path)
        t_read = time.perf_counter() - t0
    n = len(sim.aut)
    scale = 1e6 / n
    a, b = sim.state(), fresh.state()
    same = a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    return {"automata": n, "pairs": len(sim.pairs), "compression": compression, "write_s": t_write, "read_s": t_read, "bytes": size,
            "write_s_per_million": t_write * scale, "read_s_per_million": t_read * scale,
            "bytes_per_million": size * scale, "bytes_per_automaton": size / n, "datasets": len(a),
            "bitwise_roundtrip": bool(same)}
