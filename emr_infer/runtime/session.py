"""An exported emr ONNX file: its onnxruntime session and the metadata the runtime checks.

- Execution providers are chosen explicitly (``"cuda"`` or ``"CUDAExecutionProvider"``...),
  with the CPU provider always appended as the fallback. A provider this onnxruntime build
  lacks is dropped with a :class:`ProviderFallbackWarning`; an unknown name is an EmrError.
- Start-up: the optimised graph is saved once per model file (keyed by its SHA-256, the
  onnxruntime version and the providers) in the user cache folder :func:`cache_dir`. On the
  CPU provider alone, at the default level ``all``, the graph is saved fully optimised, with
  the CPU-specific layout passes, so it is also keyed by :func:`hardware_tag`; later sessions
  open it with optimisation off (0.30 s against 1.19 s for the compact N = 12 model, outputs
  bit for bit the same). A cold start (no saved graph yet) does not wait for the optimiser:
  with ``quick_start`` (the default) it gets a :class:`WarmingSession`, which runs the first
  pairs on the model file opened with optimisation off (about 0.3 s to open, a quarter slower to
  run) while a background thread optimises and saves the graph, and then runs on the
  optimised session. Those first pairs' outputs differ from the optimised graph's by float
  rounding (on the bundled model and a random pair, relative L2 1e-7 to 7e-6 per output).
  With CUDA, or at level ``extended``, the graph is saved at
  ``ORT_ENABLE_EXTENDED`` (hardware-independent) and opened at the level asked for, so only
  the remaining passes run at start-up. Each saved graph is sealed by a ``.sha256`` file
  beside it (its own hash and its source model's); a graph whose seal is missing or does not
  match (damaged, stale, or put there by anything else) is rebuilt, never run. Providers that
  compile the graph into their own nodes (OpenVINO, TensorRT, ...: anything but CPU and CUDA)
  cannot be saved so; they open the model file itself.
- The metadata (:data:`emr_infer.contract.METADATA_KEYS`) must carry this runtime's contract
  version, a positive input size matching the graph's image inputs, and every contract
  output; anything else is refused with a one-line EmrError.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import platform
import tempfile
import threading
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import onnxruntime as ort

from emr_infer.contract import CONTRACT_VERSION, INPUTS, METADATA_KEYS, OUTPUT_NAMES
from emr_infer.errors import EmrError
from emr_infer.runtime.tuning import DEFAULT_TUNING, SessionTuning

CPU = "CPUExecutionProvider"
#: Providers tried, in order, when none are requested (those this build has).
PREFERRED_PROVIDERS = ("CUDAExecutionProvider", CPU)
#: Providers whose optimised graph onnxruntime can save (the others compile nodes of their own).
SAVABLE_PROVIDERS = frozenset({"CUDAExecutionProvider", CPU})


class ProviderFallbackWarning(UserWarning):
    """A requested execution provider is not available and was dropped."""


@dataclass(frozen=True)
class ModelInfo:
    """What an exported model says about itself (its ``emr.*`` metadata).

    Attributes:
        path: the ONNX file.
        sha256: hex digest of the file.
        contract_version: equals :data:`emr_infer.contract.CONTRACT_VERSION`.
        iters: unrolled recurrent iterations N.
        input_wh: the fixed model input size (W, H).
        precision: "fp32", "fp16" or "int8".
        config_json: the model config (JSON text).
        training_json: data/steps of the checkpoint, or "untrained" (JSON text).
    """

    path: Path
    sha256: str
    contract_version: int
    iters: int
    input_wh: tuple[int, int]
    precision: str
    config_json: str
    training_json: str

    @property
    def training(self) -> object:
        """``training_json`` parsed (a dict, or the string ``"untrained"``); raw text if it is not JSON."""
        try:
            return json.loads(self.training_json)
        except ValueError:
            return self.training_json


def cache_dir() -> Path:
    """Folder for saved optimised graphs: ``$EMR_CACHE_DIR``, else ``$XDG_CACHE_HOME/emr``,
    else ``~/.cache/emr``."""
    if os.environ.get("EMR_CACHE_DIR"):
        return Path(os.environ["EMR_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "emr"


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _canonical_provider(name: str) -> str:
    known = ort.get_all_providers()
    for provider in known:
        if name.lower() in (provider.lower(), provider.lower().removesuffix("executionprovider")):
            return provider
    short = ", ".join(p.removesuffix("ExecutionProvider").lower() for p in known)
    raise EmrError(f"unknown execution provider {name!r} (known: {short})")


def resolve_providers(requested: Sequence[str] | None) -> list[str]:
    """The providers to open a session with, CPU last.

    Args:
        requested: provider names in priority order (full or short, case-insensitive), or
            None for :data:`PREFERRED_PROVIDERS`.

    Returns:
        Available providers in order, always ending with the CPU provider.
    """
    available = ort.get_available_providers()
    if requested is None:
        chosen = [p for p in PREFERRED_PROVIDERS if p in available]
    else:
        chosen = []
        for provider in map(_canonical_provider, requested):
            if provider not in available:
                warnings.warn(f"execution provider {provider} is not available in this onnxruntime "
                              f"build; falling back", ProviderFallbackWarning, stacklevel=2)
            elif provider not in chosen:
                chosen.append(provider)
    return [p for p in chosen if p != CPU] + [CPU]


_LEVELS = {"disabled": ort.GraphOptimizationLevel.ORT_DISABLE_ALL, "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
           "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED, "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL}


def _session_options(threads: int | None, level: ort.GraphOptimizationLevel,
                     tuning: SessionTuning = DEFAULT_TUNING) -> ort.SessionOptions:
    options = ort.SessionOptions()
    options.intra_op_num_threads = 0 if threads is None else int(threads)
    options.inter_op_num_threads = tuning.inter_op
    options.execution_mode = (ort.ExecutionMode.ORT_PARALLEL if tuning.mode == "parallel"
                              else ort.ExecutionMode.ORT_SEQUENTIAL)
    options.enable_mem_pattern = tuning.mem_pattern
    options.enable_cpu_mem_arena = tuning.arena
    options.graph_optimization_level = level
    options.log_severity_level = 3
    for pool in ("intra_op", "inter_op"):
        options.add_session_config_entry(f"session.{pool}.allow_spinning", "1" if tuning.spin else "0")
    return options


def _seal_path(cached: Path) -> Path:
    return cached.with_suffix(".sha256")


def _seal(cached: Path, source_sha256: str) -> None:
    """Record the saved graph's own hash and its source model's beside it."""
    _seal_path(cached).write_text(f"{file_sha256(cached)} {source_sha256}\n")


def _sealed(cached: Path, source_sha256: str) -> bool:
    """Whether ``cached`` is the graph this toolkit saved from the model ``source_sha256``: its
    record exists, names that model and matches the file's hash (a file put there by anything
    else, or damaged, is not used)."""
    try:
        recorded, source = _seal_path(cached).read_text().split()
    except (OSError, ValueError):
        return False
    return source == source_sha256 and recorded == file_sha256(cached)


@functools.cache
def hardware_tag() -> str:
    """Twelve hex digits naming what a fully optimised CPU graph depends on: the machine
    architecture, the CPU model and its instruction-set flags (onnxruntime's blocked NCHWc
    layout picks its block size from them). Read once per process."""
    parts = [platform.machine(), platform.processor()]
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as handle:
            for line in handle:
                key = line.split(":", 1)[0].strip()
                if key in ("model name", "flags", "Features", "CPU implementer", "CPU part"):
                    parts.append(line.strip())
                elif not line.strip() and len(parts) > 2:
                    break  # the first processor says it for all of them
    except OSError:
        pass
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:12]


def _save_optimised(path: Path, target: Path, options: ort.SessionOptions, providers: list[str],
                    source_sha256: str) -> ort.InferenceSession | None:
    """Open ``path`` with ``options``, saving the optimised graph atomically as ``target`` and
    sealing it; the session, or None when the cache folder cannot be written."""
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.stem}.", suffix=".onnx")
        os.close(fd)
    except OSError:
        return None
    try:
        options.optimized_model_filepath = tmp
        session = ort.InferenceSession(str(path), options, providers=providers)
        os.replace(tmp, target)
        _seal(target, source_sha256)
        return session
    except OSError:
        return None
    finally:
        Path(tmp).unlink(missing_ok=True)


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity where the system tells it)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def check_threads(threads: int | None) -> None:
    """EmrError unless ``threads`` is None or 0 (onnxruntime's default) or 1..usable cores:
    more threads than cores only spin against each other (64 on 2 cores ran 12x slower)."""
    if threads is None:
        return
    if threads < 0:
        raise EmrError(f"--threads must be >= 0 (0 = onnxruntime's default), got {threads}")
    cores = usable_cores()
    if threads > cores:
        raise EmrError(f"--threads {threads} is more than the {cores} usable CPU core(s) here; "
                       f"give 1 to {cores} (or 0 for onnxruntime's default)")


class WarmingSession:
    """A session that starts on an unoptimised graph and moves to the optimised one.

    Runs go to ``quick`` until ``build`` (called on a background thread after the first run
    has returned, so that it does not slow the first output) has returned its session; every
    later run goes to that one. A ``build`` that fails or returns None leaves the quick session
    in use. Anything but :meth:`run` (metadata, inputs, providers) is the current session's.
    The thread is not a daemon: a process that ends while it runs waits for it, so that the
    optimised graph is saved for the next start.
    """

    def __init__(self, quick: ort.InferenceSession,
                 build: Callable[[], ort.InferenceSession | None]):
        self._quick, self._build = quick, build
        self._optimised: ort.InferenceSession | None = None
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None

    @property
    def optimised(self) -> bool:
        """Whether runs now go to the optimised session."""
        return self._optimised is not None

    def _current(self) -> ort.InferenceSession:
        # quick first: _optimise sets _optimised before it drops _quick, so one of the two
        # reads holds a session even when the switch happens between them
        quick = self._quick
        optimised = self._optimised
        return optimised if optimised is not None else quick

    def _optimise(self) -> None:
        try:
            session = self._build()
        except Exception:  # the quick session goes on; the next start tries again
            session = None
        if session is not None:
            self._optimised = session
            self._quick = None  # its memory goes once a run still on it returns

    def start(self) -> None:
        """Start the background optimisation now (once; later calls do nothing)."""
        with self._lock:
            if self._thread is None:
                self._thread = threading.Thread(target=self._optimise, name="emr-optimise-graph")
                self._thread.start()

    def wait(self) -> bool:
        """Start the optimisation if it has not started, wait for it; whether it succeeded."""
        self.start()
        assert self._thread is not None
        self._thread.join()
        return self.optimised

    def run(self, output_names, input_feed, run_options=None):
        outputs = self._current().run(output_names, input_feed, run_options)
        self.start()
        return outputs

    def __getattr__(self, name: str):
        return getattr(self._current(), name)


def open_session(path: Path, sha256: str, providers: list[str], threads: int | None,
                 tuning: SessionTuning = DEFAULT_TUNING) -> ort.InferenceSession | WarmingSession:
    """An onnxruntime session for ``path``, through the saved optimised graph when possible
    (optimisation level ``extended`` or ``all``, CPU and CUDA providers; below that level, or
    with a provider that compiles its own nodes, the original file is opened at the level
    asked for). See the module docstring for the two kinds of saved graph, and for the
    :class:`WarmingSession` a cold start gets with ``tuning.quick_start``.

    Raises:
        EmrError: onnxruntime cannot load the file, or ``threads`` is out of range
            (:func:`check_threads`).
    """
    check_threads(threads)
    tag = "+".join(p.removesuffix("ExecutionProvider").lower() for p in providers)
    level = _LEVELS[tuning.opt]
    full = providers == [CPU] and tuning.opt == "all"  # saved fully optimised, for this CPU
    kind = f"all-{hardware_tag()}" if full else "extended"
    cached = cache_dir() / "optimized" / f"{sha256[:32]}-ort{ort.__version__}-{tag}-{kind}.onnx"
    try:
        if tuning.opt in ("disabled", "basic") or not SAVABLE_PROVIDERS.issuperset(providers):
            return ort.InferenceSession(str(path), _session_options(threads, level, tuning), providers=providers)
        if cached.is_file() and not _sealed(cached, sha256):
            cached.unlink(missing_ok=True)  # not ours, stale or damaged: rebuild it
        if not cached.is_file() and full and tuning.quick_start:
            quick = ort.InferenceSession(str(path), _session_options(threads, _LEVELS["disabled"], tuning),
                                         providers=providers)
            return WarmingSession(quick, functools.partial(
                _save_optimised, path, cached, _session_options(threads, level, tuning), providers, sha256))
        if not cached.is_file():
            save_level = level if full else ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED
            session = _save_optimised(path, cached, _session_options(threads, save_level, tuning),
                                      providers, sha256)
            if session is not None and full:
                return session  # the graph it saved is the one it runs
        if cached.is_file():
            open_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL if full else level
            try:
                return ort.InferenceSession(str(cached), _session_options(threads, open_level, tuning),
                                            providers=providers)
            except Exception:  # a damaged cache entry: drop it and load the original below
                cached.unlink(missing_ok=True)
                _seal_path(cached).unlink(missing_ok=True)
        return ort.InferenceSession(str(path), _session_options(threads, level, tuning), providers=providers)
    except Exception as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise EmrError(f"onnxruntime cannot load model {path}: {first}") from err


def _int_meta(meta: dict[str, str], key: str, path: Path) -> int:
    try:
        return int(meta[key])
    except ValueError:
        raise EmrError(f"model {path}: metadata {key} = {meta[key]!r} is not an integer") from None


def _check_graph(session: ort.InferenceSession, path: Path, input_wh: tuple[int, int]) -> None:
    """The graph's inputs are the contract's, with the metadata's image size, and it has every
    contract output."""
    inputs = {i.name: i for i in session.get_inputs()}
    if set(inputs) != set(INPUTS):
        raise EmrError(f"model {path} has inputs {sorted(inputs)}; the contract needs {list(INPUTS)}")
    for name in INPUTS:
        if inputs[name].type != "tensor(float)":
            raise EmrError(f"model {path}: input {name} is {inputs[name].type}, the contract needs float32")
    want = [1, 3, input_wh[1], input_wh[0]]
    for name in ("image1", "image2"):
        shape = inputs[name].shape
        if len(shape) != 4 or any(isinstance(d, int) and d != w for d, w in zip(shape, want)):
            raise EmrError(f"model {path}: input {name} has shape {shape}, metadata says {want}")
    missing = [name for name in OUTPUT_NAMES if name not in {o.name for o in session.get_outputs()}]
    if missing:
        raise EmrError(f"model {path} lacks the contract outputs {missing}")


def read_model_info(session: ort.InferenceSession, path: Path, sha256: str) -> ModelInfo:
    """Read and check the ``emr.*`` metadata of an opened model.

    Raises:
        EmrError: metadata missing or malformed, another contract version, or a graph that
            disagrees with its metadata.
    """
    meta = dict(session.get_modelmeta().custom_metadata_map)
    missing = [key for key in METADATA_KEYS if key not in meta]
    if missing:
        raise EmrError(f"model {path} is not an emr export: its metadata lacks {', '.join(missing)}")
    version = _int_meta(meta, "emr.contract_version", path)
    if version != CONTRACT_VERSION:
        raise EmrError(f"model {path} follows contract version {version}; this emr serves version "
                       f"{CONTRACT_VERSION} (re-export the checkpoint with this emr)")
    input_wh = (_int_meta(meta, "emr.input_width", path), _int_meta(meta, "emr.input_height", path))
    if min(input_wh) <= 0:
        raise EmrError(f"model {path}: metadata input size {input_wh[0]}x{input_wh[1]} is not positive")
    try:
        listed = [o["name"] for o in json.loads(meta["emr.outputs_json"])]
    except (ValueError, TypeError, KeyError):
        raise EmrError(f"model {path}: metadata emr.outputs_json is not a list of {{name, ...}}") from None
    if sorted(listed) != sorted(OUTPUT_NAMES):
        raise EmrError(f"model {path}: metadata lists outputs {listed}; the contract has {list(OUTPUT_NAMES)}")
    _check_graph(session, path, input_wh)
    return ModelInfo(path=path, sha256=sha256, contract_version=version,
                     iters=_int_meta(meta, "emr.iters", path), input_wh=input_wh,
                     precision=meta["emr.precision"], config_json=meta["emr.config_json"],
                     training_json=meta["emr.training_json"])
