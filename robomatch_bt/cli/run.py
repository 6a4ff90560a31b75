"""``robomatch run "INSTRUCTION"``: one sentence to a finished task, in simulation or on the robot.

Observe the scene, plan (offline grammar or a VLM), validate, build the tree, execute with
replanning on failure, and report the status, the subtasks and where the logs are.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from robomatch_bt.cli._skill_flags import (
    add_backend_argument,
    add_planner_arguments,
    add_plugin_argument,
    library_from_args,
    planner_from_args,
)

EPILOG = """examples:
  robomatch run "please clean up the trash" --task clean_trash --seed 3 --rerun run.rrd
  robomatch run "hand the cube over" --task transfer_cube --json
  robomatch run "clean up the trash" --planner vlm --vlm-url http://127.0.0.1:8000/v1 --vlm-model glm-4.1v
  robomatch run "clean up the trash" --robot examples/real_robot.yaml --skills trained/
  robomatch run --voice command.wav --task clean_trash --seed 3
  robomatch run --listen --speech-backend server --stt-url http://127.0.0.1:8080/v1
"""


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    where = p.add_argument_group("where to run")
    where.add_argument("--task", default=None, help="simulated task (default: inferred from the instruction)")
    where.add_argument("--seed", type=int, default=0, help="simulated layout seed (default 0)")
    where.add_argument(
        "--robot",
        default=None,
        metavar="REAL.yaml",
        help="run on the real robot described by this file (on the wall clock: learned policies compute their "
        "chunks in the background and hold the last command rather than block a 50 Hz step)",
    )
    how = p.add_argument_group("planning and skills")
    add_planner_arguments(how)
    how.add_argument(
        "--skills",
        default="sim-experts",
        help="'sim-experts' (scripted experts) or a directory of trained skills, e.g. 'trained' (default sim-experts)",
    )
    how.add_argument(
        "--sim-checkers",
        action="store_true",
        help="end trained skills by the simulator's ground truth instead of their learned checkers (diagnostic)",
    )
    how.add_argument("--max-replans", type=int, default=2, help="replans after a failure (default 2)")
    out = p.add_argument_group("output")
    out.add_argument("--rerun", default=None, metavar="FILE.rrd", help="write a Rerun recording of the run")
    out.add_argument("--spawn", action="store_true", help="show the run live in a Rerun viewer")
    out.add_argument("--log-dir", default="runs", help="where the transition log goes (default runs/)")
    out.add_argument("--max-seconds", type=float, default=None, help="time limit of the run (default: task-specific)")
    out.add_argument("--cameras", default="cam_high", help="comma-separated cameras to render (default cam_high)")
    out.add_argument("--strip", default=None, metavar="FILE.png", help="write a cam_high film strip of the subtasks")
    out.add_argument("--json", action="store_true", help="print one JSON object with the result")
    add_voice_arguments(p)


def add_voice_arguments(p: argparse.ArgumentParser) -> None:
    """``--voice`` / ``--listen`` and the speech backend's options (shared by ``run`` and ``plan``)."""
    voice = p.add_argument_group("spoken instruction (instead of INSTRUCTION)")
    said = voice.add_mutually_exclusive_group()
    said.add_argument("--voice", default=None, metavar="FILE.wav", help="take the instruction from this WAV file")
    said.add_argument("--listen", action="store_true", help="take the instruction from the microphone")
    voice.add_argument(
        "--listen-mode",
        choices=("vad", "push-to-talk"),
        default="vad",
        help="--listen: end at the first pause (vad, default) or press Enter to start and to stop",
    )
    voice.add_argument(
        "--speech-backend",
        choices=("sphinx", "whisper", "server"),
        default="sphinx",
        help="recogniser: offline pocketsphinx (default), local whisper weights, or a transcription server",
    )
    voice.add_argument("--whisper-dir", default=None, help="whisper weights folder (or ROBOMATCH_WHISPER_DIR)")
    voice.add_argument(
        "--stt-url", default=None, help="OpenAI-compatible /v1/audio/transcriptions server (or ROBOMATCH_STT_BASE_URL)"
    )
    voice.add_argument("--stt-model", default=None, help="model name on that server (or ROBOMATCH_STT_MODEL)")
    voice.add_argument("--stt-timeout", type=float, default=30.0, help="seconds per transcription request (default 30)")
    voice.add_argument(
        "--min-confidence", type=float, default=None, help="refuse transcripts below this confidence (backend default)"
    )


class VoiceError(Exception):
    """The spoken instruction could not be had (exit 2: bad file, missing package) or was refused (exit 1)."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


def hear(args: argparse.Namespace, library: Any, planner: Any) -> Any:
    """The ``Transcript`` of ``--voice`` / ``--listen`` (None when neither is given).

    Refuses (``VoiceError`` code 1) a transcript that is empty or unsure, saying what was heard
    and what the robot can do; a transcript that is heard well is still only text, which the
    planner maps or refuses like a typed instruction.
    """
    if not (getattr(args, "voice", None) or getattr(args, "listen", False)):
        return None
    if args.instruction:
        raise VoiceError("give either an INSTRUCTION or --voice / --listen, not both", 2)
    from planners.speech import NotUnderstood, SpeechError, check_transcript, listen, make_recognizer, read_wav

    abilities = planner.abilities(library) if hasattr(planner, "abilities") else sorted(library.names())
    try:
        audio = read_wav(args.voice) if args.voice else None  # a bad file fails before a recogniser loads
        recognizer = make_recognizer(
            args.speech_backend,
            library=library,
            url=args.stt_url,
            model=args.stt_model,
            weights=args.whisper_dir,
            timeout_s=args.stt_timeout,
            min_confidence=args.min_confidence,
        )
        if audio is None:
            print(
                "Press Enter, speak, press Enter again." if args.listen_mode == "push-to-talk" else "Listening...",
                file=sys.stderr,
            )
            audio = listen(mode=args.listen_mode, wait=lambda _event: input())
        transcript = recognizer.transcribe(audio)
    except SpeechError as exc:
        raise VoiceError(f"error: {exc}", 2) from None
    try:
        check_transcript(transcript, recognizer.min_confidence, abilities)
    except NotUnderstood as exc:
        raise VoiceError(f"not understood: {exc}", 1) from None
    return transcript


def log_speech(sink: Any, transcript: Any) -> None:
    """The transcript, its confidence and the audio duration into the Rerun recording's plan document."""
    conf = "unknown" if transcript.confidence is None else f"{transcript.confidence:.2f}"
    sink.log_speech(
        f"{transcript.text} (confidence {conf}, {transcript.duration_s:.2f} s of audio, "
        f"{transcript.backend}, from {transcript.source or 'audio'})"
    )


def save_speech(transcript: Any, log_dir: Path, run_id: str) -> dict[str, Any]:
    """The transcript record of the run summary, also written beside the transition log as ``RUN.speech.json``."""
    record: dict[str, Any] = transcript.to_dict()
    path = Path(log_dir) / f"{run_id}.speech.json"
    from hardware.atomic_file import write_text_atomic

    write_text_atomic(path, json.dumps({"version": 1, "run_id": run_id, **record}, indent=1) + "\n")
    record["file"] = str(path)
    return record


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "run",
        help="run a natural-language command end to end",
        description=__doc__,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "instruction",
        nargs="?",
        default=None,
        help='what to do, e.g. "please clean up the trash" (or --voice/--listen)',
    )
    add_run_arguments(p)
    add_backend_argument(p)
    add_plugin_argument(p)
    p.set_defaults(func=run_cli)


def instruction_and_library(
    args: argparse.Namespace,
    planner: Any,
    task_of: Callable[[argparse.Namespace], str | None],
    missing: str,
    on_heard: Callable[[Any], None] | None = None,
) -> tuple[Any, str | None, Any]:
    """``(transcript, task, library)``: the instruction (typed, or heard with ``--voice`` / ``--listen``
    and then written into ``args.instruction``), the simulated task ``task_of`` makes of it, and
    that task's skill library: ``run`` and ``plan`` share this, so they see the same skills.

    A spoken command is heard with the grammar of what the library can do: the task's when
    ``--task`` (or ``--robot``: every task's) already says which, else every task's, and the
    command's library is loaded once the transcript names the task; ``on_heard`` sees the
    transcript first. Raises ``VoiceError`` (code 2 with ``missing`` when there is no instruction).
    """
    on_robot = bool(getattr(args, "robot", None))
    transcript = None
    library = None
    if getattr(args, "voice", None) or getattr(args, "listen", False):
        if args.task or on_robot:
            library = library_from_args(args, None if on_robot else args.task)
        hearing = library if library is not None else library_from_args(args, None)
        transcript = hear(args, hearing, planner)
        args.instruction = transcript.text
        if on_heard is not None:
            on_heard(transcript)
    elif not args.instruction:
        raise VoiceError(missing, 2)
    task = task_of(args)
    if library is None:
        library = library_from_args(args, task)
    return transcript, task, library


def _sim_task(args: argparse.Namespace) -> str | None:
    """The simulated task to run (None on the real robot)."""
    from robomatch_bt.factories import library_task

    if args.robot:
        return None
    task = library_task(args.task, args.instruction)
    if task is None:
        from hardware.sim.tasks import task_names

        raise SystemExit(
            f"error: cannot tell which simulated task {args.instruction!r} is about; "
            f"pass --task (one of: {', '.join(task_names())})"
        )
    return task


def _make_robot(args: argparse.Namespace, task: str | None, cameras: tuple[str, ...]) -> Any:
    if task is None:
        from hardware.real.robot import RealRobot

        return RealRobot.from_config(args.robot)
    from hardware.sim.robot import SimRobot

    return SimRobot(task, seed=args.seed, cameras=cameras, render=True, lazy_images=True)  # rendered when read


def _cameras(args: argparse.Namespace, library: Any) -> tuple[str, ...]:
    """The cameras asked for plus every camera a learned skill in the library reads."""
    from robomatch_bt.command import cameras_needed

    return cameras_needed(library, tuple(c.strip() for c in args.cameras.split(",") if c.strip()))


def run_cli(args: argparse.Namespace) -> int:
    from hardware.interface import Robot
    from planners.base import PlanError
    from planners.spec import TreeSpecError
    from robomatch_bt.command import run_command
    from robomatch_bt.rendering import RenderEvery

    try:
        planner = planner_from_args(args)
    except (PlanError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    learned = args.skills != "sim-experts"
    try:
        # Learned skills load before the robot: their cameras decide what the robot renders.
        transcript, task, library = instruction_and_library(
            args,
            planner,
            _sim_task,
            "error: say what to do: an INSTRUCTION, --voice FILE.wav or --listen",
            on_heard=lambda heard: print(f"heard: {heard.describe()}", file=sys.stderr),
        )
        robot = _make_robot(args, task, _cameras(args, library))
    except VoiceError as exc:
        print(exc, file=sys.stderr)
        return exc.code
    except (FileNotFoundError, ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sink = None
    if args.rerun or args.spawn:
        from robomatch_bt.viz import RecordingRobot, RerunSink

        # every camera the robot has; those the run does not render come at a lower rate and size
        sink = RerunSink.for_robot(robot, args.rerun, spawn=args.spawn, camera_every=2)
    driven: Robot = robot
    if task is not None and not learned:
        every = 2 if sink is not None else (5 if args.strip else 0)
        driven = RenderEvery(robot, every=every)  # type: ignore[assignment]
    strip = None
    if args.strip:
        from robomatch_bt.filmstrip import FilmStrip

        strip = FilmStrip(driven)
        driven = strip  # type: ignore[assignment]
    if sink is not None:
        driven = RecordingRobot(driven, sink)  # type: ignore[arg-type]
    if transcript is not None and sink is not None:
        log_speech(sink, transcript)
    max_seconds = args.max_seconds
    if max_seconds is None and task is not None:
        max_seconds = 2.0 * robot.task.max_steps * robot.spec.dt
    try:
        with driven:
            result = run_command(
                args.instruction,
                driven,
                library,
                planner,
                log_dir=Path(args.log_dir),
                sink=sink,
                max_seconds=max_seconds,
                max_replans=args.max_replans,
                listeners=[strip.on_transition] if strip is not None else None,
            )
    except (PlanError, TreeSpecError) as exc:
        if transcript is not None and isinstance(exc, PlanError):
            from planners.speech import refusal

            print(f"not understood: {refusal(transcript, exc)}", file=sys.stderr)
            return 1
        print(f"planning failed: {exc}", file=sys.stderr)
        return 1
    finally:
        if sink is not None:
            sink.close()
    summary = result.summary()
    if transcript is not None:
        summary["speech"] = save_speech(transcript, Path(args.log_dir), result.run.run_id)
    if strip is not None:
        try:
            summary["strip_file"] = str(strip.save(args.strip))
        except (ValueError, OSError) as exc:
            print(f"warning: no film strip: {exc}", file=sys.stderr)
    if task is not None:
        summary = {"task": task, "seed": args.seed, **summary, "ground_truth": _ground_truth(robot)}
    if args.json:
        print(json.dumps(summary))
    else:
        _print_report(summary)
    return result.exit_code()


def _ground_truth(robot: Any) -> dict[str, Any]:
    """What the simulator says of the state the run ended in (the task's own success predicate),
    beside what the tree concluded: a learned checker can be wrong."""
    return {"task_success": bool(robot.task.success(robot.sim_state()))}


def _print_report(s: dict[str, Any]) -> None:
    where = f" on {s['task']} seed {s['seed']}" if "task" in s else ""
    print(f"{s['status']}{where}: {s['instruction']!r}")
    if s.get("speech"):
        sp = s["speech"]
        conf = "unknown" if sp.get("confidence") is None else f"{sp['confidence']:.2f}"
        print(f"  heard ({sp['backend']}, confidence {conf}, {sp['duration_s']:.1f} s of audio): {sp['text']!r}")
    if s.get("reason"):
        print(f"  reason: {s['reason']}")
    print(f"  plan ({s['planner']}, {s['plan_seconds'] * 1000:.0f} ms): {s['reasoning']}")
    print(f"  {'subtask':<24} {'status':<10} {'duration':>9}")
    for sub in s["subtasks"]:
        print(f"  {sub['skill']:<24} {sub['status']:<10} {sub.get('duration_s', 0.0):>8.2f}s")
    if s.get("ground_truth"):
        done = s["ground_truth"]["task_success"]
        print(f"  simulator's ground truth: the task is {'done' if done else 'NOT done'}")
    print(
        f"  {s['ticks']} ticks, {s['sim_time']:.1f} s robot time, {s['wall_time']:.1f} s wall, replans: {s['replans']}"
    )
    print(f"  transitions: {s['transitions_file']}")
    if s.get("speech", {}).get("file"):
        print(f"  transcript: {s['speech']['file']}")
    if s.get("strip_file"):
        print(f"  film strip: {s['strip_file']}")
    if s.get("rerun_file"):
        print(f"  rerun: {s['rerun_file']}  (open with: rerun {s['rerun_file']})")
