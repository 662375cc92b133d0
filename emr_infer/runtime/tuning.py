"""onnxruntime session settings beyond the thread count, as one value that can be compared.

``SessionTuning`` names the knobs that change the speed of a session of the same graph and
not its outputs beyond float rounding: the execution mode (nodes one at a time, or
independent branches in parallel on ``inter_op_threads``), the memory-pattern planner and the
CPU arena allocator, the graph optimisation level, whether idle worker threads spin-wait for
their next task (onnxruntime's default: fast hand-over, but a spinning thread holds its core
while other work of the process, a batch run's decoding and writing, waits for one), and
whether a cold start runs its first
pairs on the unoptimised graph while the optimised one is built (``quick_start``,
:class:`~emr_infer.runtime.session.WarmingSession`). The optimisation level and the quick
start change the outputs by float rounding (the others not at all). ``emr bench --session``
measures several side by side;
:data:`DEFAULT_TUNING` is what the Predictor uses unless told otherwise.

Text form (the ``--session`` option): comma-separated ``key=value`` pairs, e.g.
``mode=parallel,inter_op=2,mem_pattern=0``; keys: ``mode`` (sequential | parallel),
``inter_op`` (threads, 0 = onnxruntime's default), ``mem_pattern`` and ``arena`` (0 | 1),
``opt`` (disabled | basic | extended | all), ``spin`` (0 | 1), ``quick_start`` (0 | 1).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from emr_infer.errors import EmrError

MODES = ("sequential", "parallel")
OPT_LEVELS = ("disabled", "basic", "extended", "all")


@dataclass(frozen=True)
class SessionTuning:
    """Speed-only settings of an onnxruntime session (module docstring)."""

    mode: str = "sequential"
    inter_op: int = 0
    mem_pattern: bool = True
    arena: bool = True
    opt: str = "all"
    spin: bool = True
    quick_start: bool = True

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise EmrError(f"session mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.opt not in OPT_LEVELS:
            raise EmrError(f"session opt must be one of {', '.join(OPT_LEVELS)}, got {self.opt!r}")
        if self.inter_op < 0:
            raise EmrError(f"session inter_op must be >= 0, got {self.inter_op}")

    def text(self) -> str:
        """The settings that differ from the defaults, in the text form ("default" if none)."""
        default = SessionTuning()
        changed = [f"{f.name}={_show(getattr(self, f.name))}" for f in fields(self)
                   if getattr(self, f.name) != getattr(default, f.name)]
        return ",".join(changed) or "default"


DEFAULT_TUNING = SessionTuning()


def _show(value: object) -> str:
    return str(int(value)) if isinstance(value, bool) else str(value)


def parse_tuning(text: str) -> SessionTuning:
    """``"mode=parallel,inter_op=2"`` -> SessionTuning; ``""`` or ``"default"`` -> the defaults.

    Raises:
        EmrError: an unknown key, a malformed pair or a value out of range.
    """
    if text.strip() in ("", "default"):
        return SessionTuning()
    values: dict[str, object] = {}
    kinds = {f.name: f.type for f in fields(SessionTuning)}
    for part in text.split(","):
        key, sep, value = (s.strip() for s in part.partition("="))
        if not sep or key not in kinds:
            raise EmrError(f"--session {text!r}: expected key=value with keys {', '.join(kinds)}; got {part!r}")
        if kinds[key] == "bool":
            if value not in ("0", "1"):
                raise EmrError(f"--session {key} takes 0 or 1, got {value!r}")
            values[key] = value == "1"
        elif kinds[key] == "int":
            try:
                values[key] = int(value)
            except ValueError:
                raise EmrError(f"--session {key} takes an integer, got {value!r}") from None
        else:
            values[key] = value
    return SessionTuning(**values)
