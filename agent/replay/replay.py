"""``platoon-replay RUN``: re-run every recorded tick through the same ``decide()``.

Open loop: the recorded inputs go through :func:`agent.runtime.tick.decide`
with the recorded config (``RUN/configs/<robot>.yaml``, else the config the
log's header carries); the controller's state is carried on by the replay from
each keyframe. Without ``--set`` it reports per robot whether every tick's
record (command, q out, halt, diagnostics, events) is identical bit for bit, or
the first tick that differs, in what and by how much. With ``--set`` the same
inputs go through a changed config: what the robot would have commanded.
"""

from __future__ import annotations

import argparse
import math
import struct
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from agent.control.apc import SCALAR, SCALAR_NUMPY_ELEMENTARY
from agent.core.cliargs import EXIT_BAD_CONFIG, OneLineParser, add_config_args
from agent.core.config import (
    ConfigError,
    RobotConfig,
    load_robot_config,
    parse_override,
    robot_config_from_dict,
    set_path,
)
from agent.replay.ticklog import (
    RecordBits,
    Segment,
    diag_digest,
    encode_record,
    iter_robot_segments,
    segments_of,
)
from agent.runtime.tick import Policy, TickInputs, TickRecord, TickState, decide

MATERIAL = 1e-9
"""A difference in u, w or q larger than this share of the larger of the two
values is more than rounding (a few ulp are ~1e-16 of it). Relative, because a
what-if's first effect can be on a command of 1e-10 m/s (the centred start
begins with the error at the envelope's centre, so the first commands are tiny)."""


def _material(a: object, b: object) -> bool:
    """``a`` and ``b`` (floats; None for no q) differ by more than rounding."""
    x, y = _num(a), _num(b)
    if math.isnan(x) or math.isnan(y):
        return math.isnan(x) != math.isnan(y)
    return abs(x - y) > MATERIAL * max(abs(x), abs(y))


COMPARED = ("u", "w", "q_out", "halt", "q_in", "q_stale", "stale", "zeroed", "events", "diag")


def same_bits(a: Any, b: Any) -> bool:
    """Equal, floats bit for bit (NaN equals itself, -0.0 differs from 0.0)."""
    if isinstance(a, float) and isinstance(b, float):
        return struct.pack("<d", a) == struct.pack("<d", b)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same_bits(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(same_bits(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


def _delta(a: Any, b: Any) -> float | None:
    if isinstance(a, int | float) and isinstance(b, int | float):
        return abs(float(a) - float(b)) if math.isfinite(a) and math.isfinite(b) else math.inf
    return None


def ulps(a: float, b: float) -> int:
    """How many float64 values lie between ``a`` and ``b`` (0: the same bits)."""

    def key(v: float) -> int:
        (i,) = struct.unpack("<q", struct.pack("<d", v))
        return i if i >= 0 else -(i & 0x7FFFFFFFFFFFFFFF)

    return abs(key(a) - key(b))


@dataclass
class Difference:
    tick: int
    """The tick's index in the recording (``k``)."""
    t: float
    """The robot's clock at that tick."""
    field: str
    recorded: Any
    replayed: Any
    delta: float | None

    @property
    def ulps(self) -> int | None:
        a, b = self.recorded, self.replayed
        ok = isinstance(a, float) and isinstance(b, float) and math.isfinite(a) and math.isfinite(b)
        return ulps(a, b) if ok else None

    def text(self) -> str:
        by = f" by {self.delta:.6g}" if self.delta is not None else ""
        u = f" ({self.ulps} ulp)" if self.ulps is not None else ""
        return (
            f"tick {self.tick} (t={self.t:.4f} s) in {self.field}: recorded {self.recorded!r}, "
            f"replayed {self.replayed!r}{by}{u}"
        )


@dataclass
class RobotReplay:
    robot: str
    ticks: int = 0
    first: Difference | None = None
    """The first tick whose record differs (None: all identical)."""
    first_command: Difference | None = None
    """The first tick whose command (u, w) or q out differs."""
    first_material: Difference | None = None
    """The first tick whose u, w or q out differs by more than :data:`MATERIAL` of itself
    (a what-if's first real effect; a saturated command may differ by an ulp)."""
    differing: int = 0
    """Ticks whose command (u, w) or q out differs."""
    truncated: bool = False
    """A segment ended mid-frame (a killed process): replayed to its last whole tick."""
    max_du: float = 0.0
    max_dw: float = 0.0
    max_dq: float = 0.0
    max_ulps: int = 0
    """The largest difference in u, w or q out, in float64 steps (ulp)."""
    series: dict[str, list[float]] = field(default_factory=dict)
    """t, recorded and replayed u, w, q_out, e_d, e_beta (for the plot)."""
    wall_s: float = 0.0

    @property
    def identical(self) -> bool:
        return self.first is None

    def line(self) -> str:
        cut = " (truncated: up to the last whole tick)" if self.truncated else ""
        if self.first is None:
            return f"{self.robot}: {self.ticks} ticks, identical bit for bit{cut}"
        c = self.first_command
        cmd = "command and q identical" if c is None else f"command first differs at {c.text()}"
        if self.first_material is not None:
            first = self.first_material.text()
            cmd += f"; first by more than {MATERIAL:g} of the value at {first}"
        return (
            f"{self.robot}: {self.ticks} ticks, first difference at {self.first.text()}; "
            f"{cmd}; {self.differing} ticks differ in command or q (max |du| {self.max_du:.3g}, "
            f"|dw| {self.max_dw:.3g}, |dq| {self.max_dq:.3g}, {self.max_ulps} ulp){cut}"
        )


def _first_field(
    rec: dict[str, Any], new: dict[str, Any], compared: Sequence[str] = COMPARED
) -> tuple[str, Any, Any] | None:
    for name in compared:
        a, b = rec.get(name), new.get(name)
        if name == "diag" and a is None and "diag_digest" in rec and isinstance(b, dict):
            d = diag_digest(b)  # the log kept the diagnostics' digest only
            if d != rec["diag_digest"]:
                return "diag (digest: which one is not recorded)", rec["diag_digest"], d
        elif name == "diag" and isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(a.keys() | b.keys()):
                if not same_bits(a.get(k), b.get(k)):
                    return f"diag.{k}", a.get(k), b.get(k)
        elif not same_bits(a, b):
            return name, a, b
    return None


def _fast_same(rec: dict[str, Any], new: dict[str, Any]) -> bool:
    """Equal values (C-level dict compare; NaN makes it False) and the same bits
    for every float (0.0 == -0.0 would pass the compare): the common case fast."""
    if "diag_digest" in rec:
        rest = {k: v for k, v in rec.items() if k != "diag_digest"}
        if rest != {**new, "diag": None} or diag_digest(new["diag"]) != rec["diag_digest"]:
            return False
        return all(same_bits(rec[k], new[k]) for k in ("u", "w", "q_out", "q_in"))
    if rec != new:
        return False
    rd, nd = rec["diag"], new["diag"]
    try:
        fmt = f"<{len(rd)}d"
        if struct.pack(fmt, *rd.values()) != struct.pack(fmt, *nd.values()):
            return False
    except struct.error:
        return same_bits(rd, nd)
    return all(same_bits(rec[k], new[k]) for k in ("u", "w", "q_out", "q_in"))


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


_SERIES = ("t", "u", "u_new", "w", "w_new", "q", "q_new", "e_d", "e_d_new", "e_b", "e_b_new")


def _command_differs(rec: dict[str, Any], new: dict[str, Any]) -> bool:
    """The command (u, w) or q out is not the same bits."""
    return not (same_bits(rec["u"], new["u"]) and same_bits(rec["w"], new["w"])) or not (
        same_bits(rec["q_out"], new["q_out"])
    )


def _max_ulps(res: RobotReplay, rec: dict[str, Any], new: dict[str, Any]) -> None:
    """Raise ``res.max_ulps`` to this tick's largest finite u, w or q out ulp gap."""
    for n in ("u", "w", "q_out"):
        a, b = rec[n], new[n]
        finite = isinstance(a, float) and isinstance(b, float)
        if finite and math.isfinite(a) and math.isfinite(b):
            res.max_ulps = max(res.max_ulps, ulps(a, b))


def _append_series(
    s: dict[str, list[float]], now: float, rec: dict[str, Any], new: dict[str, Any]
) -> None:
    """One tick's recorded and replayed values for the plot (a tick that kept
    the diagnostics' digest only: the replayed ones when the digest matches)."""
    rd, nd = rec["diag"], new["diag"]
    if rd is None:
        rd = nd if diag_digest(nd) == rec.get("diag_digest") else {}
    s["t"].append(now)
    for name, a, b in (
        ("u", rec["u"], new["u"]),
        ("w", rec["w"], new["w"]),
        ("q", _num(rec["q_out"]), _num(new["q_out"])),
        ("e_d", rd.get("e_d", math.nan), nd.get("e_d", math.nan)),
        ("e_b", rd.get("e_beta", math.nan), nd.get("e_beta", math.nan)),
    ):
        s[name].append(a)
        s[f"{name}_new"].append(b)


def _compare_tick(
    res: RobotReplay,
    k: int,
    now: float,
    rec: dict[str, Any],
    new: dict[str, Any],
    compared: Sequence[str],
) -> None:
    """Fold one tick's recorded vs replayed record into ``res``: the first
    difference (any field, the command, a material one), the counts and maxima,
    and the plot series."""
    res.ticks += 1
    same = compared is COMPARED and _fast_same(rec, new)
    if same:  # the common case: nothing differs, only the plot's series grows
        if res.series:
            _append_series(res.series, now, rec, new)
        return
    diff = _first_field(rec, new, compared)
    if diff is not None and res.first is None:
        res.first = Difference(k, now, *diff, _delta(diff[1], diff[2]))
    du = abs(rec["u"] - new["u"])
    dw = abs(rec["w"] - new["w"])
    dq = abs(_num(rec["q_out"]) - _num(new["q_out"])) if rec["q_out"] is not None else 0.0
    if _command_differs(rec, new):
        res.differing += 1
        if res.first_command is None:
            name = next(n for n in ("u", "w", "q_out") if not same_bits(rec[n], new[n]))
            d = _delta(rec[name], new[name])
            res.first_command = Difference(k, now, name, rec[name], new[name], d)
    _max_ulps(res, rec, new)
    moved = [n for n in ("u", "w", "q_out") if _material(rec[n], new[n])]
    if res.first_material is None and moved:
        name = moved[0]
        d = _delta(rec[name], new[name])
        res.first_material = Difference(k, now, name, rec[name], new[name], d)
    res.max_du, res.max_dw = max(res.max_du, du), max(res.max_dw, dw)
    res.max_dq = max(res.max_dq, dq if math.isfinite(dq) else 0.0)
    if res.series:
        _append_series(res.series, now, rec, new)


def _same_as_bits(bits: RecordBits, r: TickRecord) -> bool:
    """The replayed record ``r`` is the recorded one bit for bit, judged on the
    bulk decoder's :class:`RecordBits` (one ``struct.pack`` and a bytes compare
    instead of building and comparing two dicts); False also when the record
    has anything rare (stale inputs, guard reasons, events): then the full
    compare decides."""
    if bits.rare or r.stale or r.zeroed or r.events:
        return False
    if (r.q_out is not None) != bits.has_q_out or r.halt != bits.halt:
        return False
    if r.q_stale != bits.q_stale or tuple(r.diag) != bits.keys:
        return False
    head = (r.u, r.w, r.q_out, r.q_in) if bits.has_q_out else (r.u, r.w, r.q_in)
    if bits.digest is not None:
        return struct.pack(f"<{len(head)}d", *head) == bits.floats and (
            diag_digest(r.diag) == bits.digest
        )
    try:
        return struct.pack(f"<{len(head) + len(r.diag)}d", *head, *r.diag.values()) == bits.floats
    except struct.error:  # a diagnostic that is not a float: the full compare
        return False


def _with_state(x: TickInputs, state: TickState) -> TickInputs:
    """``dataclasses.replace(x, state=state)`` without its per-field work (a
    copy of the frozen instance's fields: ~5 us -> ~1 us a tick)."""
    y = object.__new__(TickInputs)
    y.__dict__.update(x.__dict__)
    y.__dict__["state"] = state
    return y


def replay_segments(
    policy: Policy, robot: str, segments: list[Segment], series: bool = True
) -> RobotReplay:
    """Replay one robot's segments (each from its first keyframe) through
    ``decide``; ``series``: keep the plot's per-tick values (~4 us a tick)."""
    res = RobotReplay(robot)
    res.series = {k: [] for k in _SERIES} if series else {}
    policy = replace(policy, reuse_scans=True)  # the decoder's scans are read-only, ours
    t0 = time.perf_counter()
    for seg in segments:
        res.truncated |= not seg.clean
        compared = seg.header.get("compare") or COMPARED
        state: TickState | None = None
        for tick in seg.ticks:
            x = tick.inputs
            if tick.keyframe:
                state = x.state
            if state is None:
                continue  # no keyframe yet in this segment (cannot happen when written whole)
            r = decide(policy, x if tick.keyframe else _with_state(x, state))
            state = r.state
            bits = tick.bits
            if bits is not None and _same_as_bits(bits, r):  # every field: any `compared`
                res.ticks += 1  # identical: nothing to fold in but the plot's series
                if res.series:
                    _append_series(res.series, x.now, tick.record, encode_record(r))
                continue
            _compare_tick(res, tick.k, x.now, tick.record, encode_record(r), compared)
    res.wall_s = time.perf_counter() - t0
    return res


def elementary_of(header: dict[str, Any]) -> Any:
    """The law's elementary functions the recorded ticks were computed with
    (the header's ``elementary``): numpy's for the in-process backend (its
    batch runs numpy's SIMD log), libm's (the robot's) otherwise. Replaying
    through the same ones makes an in-process replay bit for bit too."""
    return SCALAR_NUMPY_ELEMENTARY if header.get("elementary") == "numpy" else SCALAR


def load_config_for(
    run: Path, robot: str, header: dict[str, Any], overrides: Sequence[str]
) -> RobotConfig:
    """The config the robot ran with (``RUN/configs/<robot>.yaml`` or the log's
    header), with ``overrides`` applied."""
    yaml_path = run / "configs" / f"{robot}.yaml" if run.is_dir() else None
    if yaml_path is not None and yaml_path.is_file():
        return load_robot_config(yaml_path, list(overrides))
    data = header.get("config") or {}
    for item in overrides:
        k, v = parse_override(item)
        set_path(data, k, v)
    return robot_config_from_dict(data, f"{robot}'s recorded config")


def replay_run(
    run: str | Path,
    robots: Sequence[str] = (),
    overrides: Sequence[str] = (),
    series: bool = True,
) -> list[RobotReplay]:
    """Replay every robot (of ``robots``) recorded under ``run``; ``series``:
    keep the per-tick values the plot draws (``platoon-replay`` only with --plot)."""
    run = Path(run)
    out = []
    for rid, segs in iter_robot_segments(run, robots):
        cfg = load_config_for(run, rid, segs[0].header, overrides)
        policy = Policy.from_config(cfg, elementary_of(segs[0].header))
        out.append(replay_segments(policy, rid, segs, series))
    return out


def plot(results: list[RobotReplay], path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise SystemExit(
            "platoon-replay: --plot needs matplotlib: pip install 'platoon[replay-plots]'"
        ) from None
    from agent.core.files import atomic_output

    fig, axes = plt.subplots(4, len(results), figsize=(4.5 * len(results), 9), squeeze=False)
    for j, r in enumerate(results):
        s = r.series
        for i, (key, label) in enumerate(
            (("u", "u [m/s]"), ("w", "w [rad/s]"), ("e_d", "e_d [m]"), ("e_b", "e_beta [rad]"))
        ):
            ax = axes[i][j]
            ax.plot(s["t"], s[key], "k-", lw=1, label="recorded")
            ax.plot(s["t"], s[f"{key}_new"], "r--", lw=1, label="what-if")
            ax.set_ylabel(label)
            if i == 0:
                ax.set_title(r.robot)
                ax.legend(loc="best", fontsize=7)
        axes[-1][j].set_xlabel("t [s]")
    fig.tight_layout()
    with atomic_output(path) as f:
        fig.savefig(f, format="png", dpi=90)
    plt.close(fig)


def _parser() -> OneLineParser:
    """platoon-replay's command line (kept apart so main reads as check, replay, report)."""
    p = OneLineParser(
        prog="platoon-replay",
        description=(
            "Re-run a recording's ticks through the same decide() with the recorded config "
            "and report per robot whether every command and q out is identical bit for bit "
            "(exit 0), or the first tick that differs and by how much (exit 1). With --set, "
            "replay the same inputs through a changed config (open loop: what the robot "
            "would have commanded) and report the difference (exit 0)."
        ),
    )
    p.add_argument(
        "run",
        metavar="RUN",
        help="a run directory (with ticks/), a ticks/ directory or one .ticks file",
    )
    p.add_argument(
        "--robot", action="append", default=[], metavar="ID", help="only this robot (repeatable)"
    )
    add_config_args(
        p,
        with_config=False,
        set_help="what-if: override a config field, e.g. controller.k_d=2 (repeatable; YAML)",
    )
    p.add_argument(
        "--plot",
        metavar="PNG",
        help="plot recorded vs replayed u, w, e_d, e_beta (needs matplotlib)",
    )
    return p


def _bad_args(run: Path, args: argparse.Namespace) -> str | None:
    """Why the command line cannot be replayed (checked before any work), or None."""
    if not run.exists():
        return f"{run}: no such file or directory"
    if not segments_of(run):
        return f"{run}: no tick log (*.ticks) there"
    if args.plot and not Path(args.plot).parent.is_dir():
        return f"--plot {args.plot}: no such directory"
    return None


def _report(results: list[RobotReplay], args: argparse.Namespace) -> int:
    """Print one line per robot (and the plot); the exit code: 1 only when a plain
    replay (no --set) is not identical bit for bit."""
    what_if = bool(args.overrides)
    if what_if:
        print(f"what-if {' '.join(args.overrides)} (open loop, the recorded inputs):")
    for r in results:
        rate = r.ticks / max(r.wall_s, 1e-9)
        print(f"{r.line()} [{rate:.0f} ticks/s]")
    if args.plot:
        plot(results, Path(args.plot))
        print(f"plot: {args.plot}")
    if what_if:
        return 0
    return 0 if all(r.identical for r in results) else 1


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    run = Path(args.run)
    bad = _bad_args(run, args)
    if bad is not None:
        print(f"platoon-replay: {bad}", file=sys.stderr)
        return EXIT_BAD_CONFIG
    try:
        results = replay_run(run, args.robot, args.overrides, series=bool(args.plot))
    except ConfigError as exc:
        print(f"platoon-replay: {exc}", file=sys.stderr)
        return EXIT_BAD_CONFIG
    except ValueError as exc:
        print(f"platoon-replay: {exc}", file=sys.stderr)
        return EXIT_BAD_CONFIG
    if not results:
        print(f"platoon-replay: --robot {','.join(args.robot)}: not in {run}", file=sys.stderr)
        return EXIT_BAD_CONFIG
    return _report(results, args)


if __name__ == "__main__":
    raise SystemExit(main())
