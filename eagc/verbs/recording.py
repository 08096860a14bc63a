"""Verbs on a recording: ``info``, ``recover``, ``report``, ``plot``, ``export``, ``verify``,
``replay``. Each reads only the file (and, for replay, a Zenoh endpoint)."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from eagc.errors import UsageError
from eagc.safefiles import atomic_path, check_output


def add_overwrite_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")


def add_info_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path, help="an MCAP recording")
    p.add_argument("--json", action="store_true")


def info(args: argparse.Namespace) -> int:
    """Channels, message counts, time range, metadata and attachments (like ``mcap info``)."""
    from recordings.mcapio import open_recording

    rec = open_recording(args.file)
    span = (rec.end_ns - rec.start_ns) / 1e9
    channels = sorted(((c.topic, c.metadata.get("kind", ""), c.message_encoding,
                        rec.schemas[c.schema_id].name if c.schema_id in rec.schemas else "",
                        rec.counts.get(cid, 0)) for cid, c in rec.channels.items()))
    if args.json:
        print(json.dumps({
            "file": str(rec.path), "profile": rec.profile, "library": rec.library,
            "messages": rec.message_count, "start_ns": rec.start_ns, "end_ns": rec.end_ns,
            "channels": [{"topic": t, "kind": k, "encoding": e, "schema": s, "messages": n}
                         for t, k, e, s, n in channels],
            "metadata": rec.metadata,
            "attachments": {n: len(d) for n, d in rec.attachments.items()}}, indent=1))
        return 0
    print(f"file:        {rec.path} ({rec.path.stat().st_size / 1e6:.2f} MB)")
    print(f"library:     {rec.library}, profile {rec.profile}")
    print(f"messages:    {rec.message_count} on {len(channels)} channels")
    print(f"duration:    {span:.3f} s (log time)")
    width = max((len(t) for t, *_ in channels), default=10)
    print("channels:")
    for t, k, e, s, n in channels:
        print(f"  {t:<{width}}  {n:7d} msgs  {k:5s} {e} [{s}]")
    for name, meta in rec.metadata.items():
        print(f"metadata {name}:")
        for key, val in meta.items():
            shown = val if len(val) <= 100 else val[:97] + "..."
            print(f"  {key}: {shown}")
    for name, data in rec.attachments.items():
        print(f"attachment: {name} ({len(data)} bytes)")
    return 0


PROGRESS_AFTER_S = 1.0  # a read that takes longer shows how far it is
PROGRESS_EVERY_S = (0.5, 5.0)  # between two updates: on a terminal, in a log


def reading_progress(verb: str, path: Path):
    """A ``ReadProgress`` for a verb reading ``path``: 'eagc VERB: read P % of FILE'
    (``slow_progress``)."""
    return slow_progress(lambda share: f"eagc {verb}: read {100 * share:3.0f} % of {path.name}")


def slow_progress(text):
    """A callback taking the share of some work done (0 to 1) that says ``text(share)``
    and the seconds so far on stderr once the work has taken PROGRESS_AFTER_S (nothing for
    short work), rewritten in place on a terminal, a line at a time in a log; the end
    (share 1) always, once something was said."""
    start = time.monotonic()
    tty = sys.stderr.isatty()
    every = PROGRESS_EVERY_S[not tty]
    state = {"next": start + PROGRESS_AFTER_S, "shown": False, "ended": False}

    def show(share: float) -> None:
        now = time.monotonic()
        done = share >= 1.0  # said once a line is open, whenever it comes; then no more
        if state["ended"] or (now < state["next"] and not (done and state["shown"])):
            return
        state["next"], state["shown"], state["ended"] = now + every, True, done
        msg = f"{text(share)} ({now - start:.0f} s)"
        sys.stderr.write(("\r" + msg if tty else msg) + ("" if tty and not done else "\n"))
        sys.stderr.flush()

    return show


def slow_steps(prefix: str):
    """A callback taking what a long computation is doing (a line of text) that says it on
    stderr after ``prefix``, with the seconds so far, once the work has taken
    PROGRESS_AFTER_S (nothing for short work), at most a line every PROGRESS_EVERY_S
    (its results follow on stdout: no line is rewritten)."""
    start = time.monotonic()
    every = PROGRESS_EVERY_S[not sys.stderr.isatty()]
    state = {"next": start + PROGRESS_AFTER_S}

    def show(text: str) -> None:
        now = time.monotonic()
        if now < state["next"]:
            return
        state["next"] = now + every
        msg = f"{prefix}: {text} ({now - start:.0f} s)"
        sys.stderr.write(msg + "\n")
        sys.stderr.flush()

    return show


def add_recover_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path, help="an MCAP file whose writer did not finish it")
    p.add_argument("-o", "--output", type=Path, default=None,
                   help="where to write the recovered file (default FILE.recovered.mcap)")
    add_overwrite_argument(p)


def recover(args: argparse.Namespace) -> int:
    """Write a valid copy holding every complete chunk of an unfinished file."""
    from recordings.mcapio import open_recording
    from recordings.mcapio import recover as do_recover

    out = args.output or args.file.with_suffix(".recovered.mcap")
    check_output(out, args.overwrite, (args.file,), "--output")
    with atomic_path(out) as tmp:
        counts = do_recover(args.file, tmp, reading_progress("recover", args.file))
        rec = open_recording(tmp)
    print(f"recovered {counts['messages']} messages on {counts['channels']} channels "
          f"({counts['metadata']} metadata, {counts['attachments']} attachments) into {out}; "
          f"{'the damaged tail was dropped' if counts['damaged'] else 'no damage found'}; "
          f"{rec.message_count} messages readable")
    return 0


def add_report_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path)
    p.add_argument("--json", action="store_true", help="the summary.json keys")


def report(args: argparse.Namespace) -> int:
    """The run's metrics, computed from the recording alone."""
    from recordings.report import summarize_recording

    run = summarize_recording(args.file, progress=reading_progress("report", args.file))
    s = run.summary
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(f"{s['case']} / {s['control']} / {s['duration_s']:g} s "
          f"({run.rec.metadata.get('run', {}).get('clock', '')})")
    print(f"{'generator':>10} {'df end (mHz)':>13} {'df peak (mHz)':>14} {'osc RMS (mHz)':>14} "
          f"{'share':>7} {'z_c (pu s)':>11}")
    for g in s["freq_dev_final_hz"]:
        print(f"{g:>10} {1e3 * s['freq_dev_final_hz'][g]:13.4f} {1e3 * s['freq_dev_peak_hz'][g]:14.2f} "
              f"{s['osc_rms_mhz'][g]:14.5f} {s['gen_share'][g]:7.4f} {s['z']['component'][g]:11.5f}")
    print(f"{'area':>10} {'ACE end (MW)':>13} {'tie dev (MW)':>14} {'z_r (pu s)':>14}")
    for a in s["ace_final_mw"]:
        print(f"{a:>10} {s['ace_final_mw'][a]:13.5f} {s['tie_dev_final_mw'][a]:14.5f} "
              f"{s['z']['area'][a]:14.5f}")
    _print_judging(s)
    print(f"z_s = {s['z']['system']:.5f} pu s; control cost {s['control_cost']:.5f} pu^2 s; "
          f"{completeness(s)}")
    return 0


def _print_judging(s: dict) -> None:
    """NERC measures, settling, mileage: the lines of ``report`` the field judges AGC by."""
    def num(x: float | None, spec: str) -> str:  # null (no such figure) as a dash
        return format(x, spec) if x is not None else format("—", f">{spec.split('.')[0]}")

    n = s["nerc"]
    print(f"{'area':>10} {'B (MW/0.1Hz)':>13} {'CPS1 (%)':>9} {'CPS2 (%)':>9} {'BAAL min out':>13}")
    for a, b in n["bias_mw_per_01hz"].items():
        print(f"{a:>10} {b:13.3f} {num(n['cps1_percent'][a], '9.1f')} "
              f"{num(n['cps2_percent'][a], '9.1f')} "
              f"{n['baal'][a]['minutes_beyond']:5d} of {n['baal'][a]['minutes']:<5d}")
    fr = n["frequency_response"]
    if fr is not None:
        frm = ("— (B within the case's fr_min_change_hz of A: the frequency was restored "
               "before B's window)" if fr.get("restored_by_B")
               else f"{num(fr['frm_mw_per_01hz'], '.3f')} MW/0.1 Hz")
        print(f"frequency response: A {num(fr['A_hz'], '.4f')} Hz, B {num(fr['B_hz'], '.4f')} Hz, "
              f"C {num(fr['C_hz'], '.4f')} Hz at {num(fr['t_C_s'], '.2f')} s; FRM {frm}")
    settle = ", ".join(f"±{band} {num(v, '.2f')} s" for band, v in s["settling_s"].items())
    mileage = sum(s["mileage_mw"].values())
    print(f"settling after the first event: {settle}; regulation mileage {mileage:.3f} MW")


def completeness(s: dict) -> str:
    """What a summary's recording covers, in words: never a count it does not know."""
    m = s["messages"]
    if m["sent"] is None:
        return (f"incomplete: {s['recorded_s']:g} of {s['duration_s']:g} s, "
                f"{m['recorded']} messages recorded, counts unknown (no end-of-stream from "
                "every sender)")
    if not s.get("complete", m["complete"]):
        lost = f"{m['lost']} lost" if m["lost"] else "none lost"
        return (f"incomplete: {s['recorded_s']:g} of {s['duration_s']:g} s, messages "
                f"recorded {m['recorded']} of {m['sent']} sent ({lost})")
    return f"messages recorded {m['recorded']} of {m['sent']} sent (complete)"


def add_plot_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path)
    p.add_argument("-o", "--output", type=Path, required=True, help="PNG to write")
    add_overwrite_argument(p)


def plot(args: argparse.Namespace) -> int:
    """Frequencies, tie-line deviations, interaction variables and controls (Figs. 2-3 style)."""
    from eagc.figures import plot_run
    from recordings.report import load_trajectories, recorded_control

    check_output(args.output, args.overwrite, (args.file,), "--output")
    rec, case, traj = load_trajectories(args.file, reading_progress("plot", args.file))
    plot_run(traj, args.output, title=f"{case.name} — {recorded_control(rec)}",
             f_base_hz=case.f_base_hz, s_base_mva=case.s_base_mva, gen_ids=case.gens.ids,
             area_ids=case.areas.ids, faults=case.scenario.faults)
    print(f"wrote {args.output}")
    return 0


def add_export_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path)
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--csv", type=Path, metavar="DIR", help="one CSV per channel into DIR")
    g.add_argument("--json-mcap", type=Path, metavar="OUT", help="a JSON-encoded MCAP copy")
    add_overwrite_argument(p)


def export(args: argparse.Namespace) -> int:
    from recordings.export import export_csv, export_json_mcap
    from recordings.mcapio import open_recording

    open_recording(args.file)  # a clear error for a bad file before anything is written
    if args.csv:
        check_csv_dir(args.csv, args.overwrite)
        counts = export_csv(args.file, args.csv, reading_progress("export", args.file))
        print(f"wrote {len(counts)} CSV files ({sum(counts.values())} rows) into {args.csv}")
    else:
        check_output(args.json_mcap, args.overwrite, (args.file,), "--json-mcap")
        with atomic_path(args.json_mcap) as tmp:
            n = export_json_mcap(args.file, tmp, reading_progress("export", args.file))
        print(f"wrote {n} JSON messages into {args.json_mcap}")
    return 0


def check_csv_dir(out: Path, overwrite: bool) -> None:
    """``--csv DIR``: a directory that holds no CSV yet (without ``--overwrite``), creatable
    and writable."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"--csv {out}: exists and is not a directory")
    if out.is_dir() and any(out.glob("*.csv")) and not overwrite:
        raise UsageError(f"--csv {out}: already holds CSV files; choose another directory "
                         "or pass --overwrite")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--csv {out}: cannot create directory ({exc.strerror})") from None
    check_output(out / ".eagc-export", True, (), "--csv")


def add_verify_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path)
    p.add_argument("--process", action="append", default=None,
                   help="plant, gen/ID, area/ID or coordinator (repeatable; default: all)")
    p.add_argument("--report", action="store_true", help="show the first differing message")


def verify(args: argparse.Namespace) -> int:
    """Re-execute processes from their recorded inputs; exit 1 if an output differs."""
    from recordings.report import recording_and_case
    from recordings.verify import RecordedIO, check_processes, processes_of
    from recordings.verify import verify as do_verify

    case = recording_and_case(args.file)[1]
    check_processes(case, args.process or [])  # before the file is read (minutes if large)
    names = args.process or processes_of(case)
    t0 = time.monotonic()
    recorded = RecordedIO(args.file, reading_progress("verify", args.file), case)  # once
    print(f"eagc verify: {args.file} read in {time.monotonic() - t0:.1f} s; re-executing "
          f"{len(names)} process{'es' if len(names) > 1 else ''}", file=sys.stderr, flush=True)
    bad = 0
    for name in names:
        progress = slow_progress(lambda share, name=name:
                                 f"eagc verify: {name} re-executed to {100 * share:3.0f} %")
        res = do_verify(recorded, name, progress)
        progress(1.0)
        status = "DIFFERS" if not res.ok else f"truncated: {res.truncated}" \
            if res.truncated else "identical"
        print(f"{name}: {status} ({res.compared} messages compared)", flush=True)
        if not res.ok:
            bad += 1
            if args.report:
                print(f"  first difference: {res.first_difference}")
    return 1 if bad else 0


def add_replay_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path)
    p.add_argument("--connect", required=True, metavar="tcp/HOST:PORT", help="Zenoh router")
    p.add_argument("--rate", type=float, default=1.0, help="playback rate (2 = twice as fast)")
    p.add_argument("--loop", action="store_true")
    p.add_argument("--start-offset", type=float, default=0.0, help="s after the first message")
    p.add_argument("--duration", type=float, default=None, help="s of the recording to play")
    p.add_argument("--topics", nargs="+", default=[], help="key patterns to play (fnmatch)")
    p.add_argument("--exclude-topics", nargs="+", default=[], help="key patterns to skip")
    p.add_argument("--run-id", default=None, help="republish under this run id")
    p.add_argument("--clock", action="store_true", help="publish the simulated clock")
    p.add_argument("--into-live-run", action="store_true",
                   help="allow publishing under a run id that is live now (its processes "
                        "and recorder still reject every replayed message)")


def replay(args: argparse.Namespace) -> int:
    """Republish onto Zenoh with the original timing; space pauses, s steps, q quits."""
    from eagc.verbs.run import check_connect
    from recordings.replay import Controls, ReplayOptions, keyboard
    from recordings.replay import replay as do_replay
    from wire.protocol import check_id

    if not (math.isfinite(args.rate) and args.rate > 0):
        raise UsageError(f"--rate must be a positive number (got {args.rate})")
    if args.start_offset < 0 or (args.duration is not None and not args.duration > 0):
        raise UsageError("--start-offset must be >= 0 and --duration > 0")
    if args.run_id is not None:
        try:
            check_id("--run-id", args.run_id)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    check_connect(args.connect)
    opts = ReplayOptions(args.rate, args.loop, args.start_offset, args.duration, args.topics,
                         args.exclude_topics, args.run_id, args.clock, args.into_live_run)
    controls = Controls()
    keyboard(controls)
    res = do_replay(args.file, args.connect, opts, controls)
    print(f"replayed {res.published} messages in {res.play_s:.2f} s", file=sys.stderr)
    return 0
