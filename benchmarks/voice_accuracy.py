"""Speech recognition accuracy on the committed spoken-command corpus, per available backend.

For every utterance of ``tests/data/voice/manifest.json`` the recogniser's transcript goes
through the same refusal rules as ``robomatch run --voice`` and then to the offline planner
(sim-expert library, no scene image). Reported per backend:

- exact: the transcript equals the written instruction (case, punctuation and spacing aside);
- same plan: the planner gives the same skills as for the written text (for the commands it
  must refuse: the voice command is refused too) — what matters;
- refused: plannable commands refused (nothing heard, unsure, or not mappable);
- wrong plans: a plan different from the text's, or any plan for a command to refuse. These
  would have been executed; the target is 0.

Backends: ``sphinx`` always (when pocketsphinx is installed); ``whisper`` when
``$ROBOMATCH_WHISPER_DIR`` (or ``--whisper-dir``) names local weights; ``server`` when
``$ROBOMATCH_STT_BASE_URL`` (or ``--stt-url``) names a transcription server.

    .venv/bin/python benchmarks/voice_accuracy.py [--backend sphinx] [--limit N] [--verbose] [--json]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planners.base import PlanError  # noqa: E402
from planners.offline import OfflinePlanner  # noqa: E402
from planners.spec import skill_names  # noqa: E402
from planners.speech import SpeechError, check_transcript, make_recognizer, read_wav  # noqa: E402
from planners.speech.base import Recognizer  # noqa: E402
from skills.library import SkillLibrary  # noqa: E402
from skills.sim_experts import sim_expert_library  # noqa: E402

CORPUS = ROOT / "tests" / "data" / "voice"


def normalise(text: str) -> str:
    """Lower case, words and numbers only: "Hand the cube over, then ..." -> "hand the cube over then ..."."""
    return " ".join(re.findall(r"-?\d+(?:\.\d+)?|[a-z']+", text.lower()))


def available(args: argparse.Namespace) -> list[str]:
    """The backends this machine can run, in order."""
    names: list[str] = []
    try:
        import pocketsphinx  # noqa: F401

        names.append("sphinx")
    except ImportError:
        print("sphinx: skipped (pocketsphinx is not installed)")
    if args.whisper_dir or os.environ.get("ROBOMATCH_WHISPER_DIR"):
        names.append("whisper")
    else:
        print("whisper: skipped (no --whisper-dir / ROBOMATCH_WHISPER_DIR)")
    if args.stt_url or os.environ.get("ROBOMATCH_STT_BASE_URL"):
        names.append("server")
    else:
        print("server: skipped (no --stt-url / ROBOMATCH_STT_BASE_URL)")
    return names


def evaluate(
    recognizer: Recognizer, corpus: Path, entries: list[dict[str, Any]], library: SkillLibrary, verbose: bool
) -> dict[str, Any]:
    """Counts over ``entries`` for one recogniser (see the module docstring)."""
    planner = OfflinePlanner()
    counts = {"utterances": 0, "exact": 0, "same_plan": 0, "refused": 0, "wrong_plans": 0}
    wrong: list[dict[str, Any]] = []
    decode_s = 0.0
    for e in entries:
        audio = read_wav(corpus / e["file"])
        transcript = recognizer.transcribe(audio)
        decode_s += transcript.decode_s
        got: list[str] | None = None
        why = ""
        try:
            check_transcript(transcript, recognizer.min_confidence)
            got = skill_names(planner.plan(transcript.text, None, library).tree)
        except PlanError as exc:
            why = str(exc).split("\n", 1)[0]
        want = e["skills"]
        counts["utterances"] += 1
        counts["exact"] += normalise(transcript.text) == normalise(e["text"])
        if got == want:
            counts["same_plan"] += 1
            verdict = "ok"
        elif got is None:
            counts["refused"] += 1
            verdict = "refused"
        else:
            counts["wrong_plans"] += 1
            verdict = "WRONG"
            wrong.append({"file": e["file"], "text": e["text"], "heard": transcript.text})
        if verbose:
            conf = "-" if transcript.confidence is None else f"{transcript.confidence:.2f}"
            print(f"  {verdict:7} {e['file']:38} {e['text']!r} -> {transcript.text!r} ({conf}) {why[:80]}")
    n = max(1, counts["utterances"])
    return {
        **counts,
        "same_plan_rate": round(counts["same_plan"] / n, 4),
        "exact_rate": round(counts["exact"] / n, 4),
        "mean_decode_s": round(decode_s / n, 3),
        "wrong": wrong,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--backend", action="append", choices=("sphinx", "whisper", "server"), help="only these")
    parser.add_argument("--corpus", default=str(CORPUS), help="folder with manifest.json and the WAV files")
    parser.add_argument("--limit", type=int, default=None, help="only the first N utterances")
    parser.add_argument("--whisper-dir", default=None, help="local whisper weights (or ROBOMATCH_WHISPER_DIR)")
    parser.add_argument("--stt-url", default=None, help="transcription server (or ROBOMATCH_STT_BASE_URL)")
    parser.add_argument("--stt-model", default=None, help="model on that server (or ROBOMATCH_STT_MODEL)")
    parser.add_argument("--verbose", action="store_true", help="one line per utterance")
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    corpus = Path(args.corpus)
    manifest = json.loads((corpus / "manifest.json").read_text())
    entries = manifest["utterances"][: args.limit]
    library = sim_expert_library()
    voices = sorted({e["voice"] for e in entries})
    print(f"{len(entries)} utterances, {len(voices)} voices ({', '.join(voices)}), {corpus}")
    results: dict[str, Any] = {}
    for name in args.backend or available(args):
        try:
            started = time.perf_counter()
            recognizer = make_recognizer(
                name, library=library, url=args.stt_url, model=args.stt_model, weights=args.whisper_dir
            )
            setup = time.perf_counter() - started
            result = evaluate(recognizer, corpus, entries, library, args.verbose)
        except SpeechError as exc:
            print(f"{name}: skipped ({exc})")
            continue
        result["setup_s"] = round(setup, 2)
        results[name] = result
        n = result["utterances"]
        print(
            f"{name:8} exact {result['exact']}/{n} ({result['exact_rate']:.0%})  "
            f"same plan {result['same_plan']}/{n} ({result['same_plan_rate']:.0%})  "
            f"refused {result['refused']}  wrong plans {result['wrong_plans']}  "
            f"({result['mean_decode_s']:.2f} s per utterance, setup {setup:.1f} s)"
        )
        for w in result["wrong"]:
            print(f"  wrong plan: {w['file']}: {w['text']!r} heard as {w['heard']!r}")
    if args.json:
        print(json.dumps(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
