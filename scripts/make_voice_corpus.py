"""Synthesise the spoken-command corpus: tests/data/voice/*.wav and manifest.json.

Each command the offline planner covers (every task, the single-step abilities, compositions)
plus two it must refuse is spoken by espeak-ng in three of five voice settings (accent, voice
variant, speed, pitch), resampled to 16 kHz mono 16-bit, trimmed to 0.1 s of silence at each
end, scaled to a per-utterance level and given a little white noise (20-30 dB SNR), all seeded
by the file name, so a rerun writes the same corpus. Only needed to regenerate the fixtures:
the committed WAVs are what the tests and ``benchmarks/voice_accuracy.py`` read.

    .venv/bin/python scripts/make_voice_corpus.py [--out tests/data/voice] [--espeak /usr/bin/espeak-ng]
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import subprocess
import sys
import tempfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from planners.speech.audio import SAMPLE_RATE, Audio, read_wav, write_wav

log = logging.getLogger("make_voice_corpus")

ROOT = Path(__file__).resolve().parents[1]
MANIFEST_VERSION = 1

# (id, the instruction as written, what espeak-ng says when it differs, what the planner should do)
COMMANDS: list[tuple[str, str, str | None, str]] = [
    ("clean_trash_please", "please clean up the trash", None, "plan"),
    ("clean_trash_rubbish", "throw the rubbish in the bin", None, "plan"),
    ("clean_trash_garbage", "get rid of the garbage on the table", None, "plan"),
    ("transfer_cube_handover", "hand the cube over to the left arm", None, "plan"),
    ("transfer_cube_pass", "pass the block to the other hand", None, "plan"),
    ("insertion_socket", "insert the peg into the socket", None, "plan"),
    ("insertion_hole", "put the peg in the hole", None, "plan"),
    ("wipe_table_wipe", "wipe the table", None, "plan"),
    ("wipe_table_scrub", "scrub the stain with the sponge", None, "plan"),
    ("sort_workpiece_colour", "sort the workpieces by colour", None, "plan"),
    ("deliver_tool_bring", "bring the screw and the pouch to the workbench", None, "plan"),
    ("deliver_tool_tools", "deliver the tools to the workbench", None, "plan"),
    ("step_home_arms", "home the arms", None, "plan"),
    ("step_open_gripper", "open the left gripper", None, "plan"),
    ("step_come_back", "come back to the start", None, "plan"),
    ("step_drive", "drive to x 1.5 y -0.5", "drive to x one point five, y minus zero point five", "plan"),
    ("compose_cube_then_trash", "hand the cube over, then clean up the trash", None, "plan"),
    ("compose_wipe_then_home", "wipe the table and then home the arms", None, "plan"),
    ("refuse_coffee", "make me a cup of coffee", None, "refuse"),
    ("refuse_window", "open the window", None, "refuse"),
]

# (label, espeak-ng voice, words per minute, pitch 0-99)
VOICES: list[tuple[str, str, int, int]] = [
    ("us", "en-us", 165, 50),
    ("nyc", "en-us-nyc", 160, 45),
    ("usf", "en-us+f2", 150, 60),
    ("usm", "en-us+m3", 175, 40),
    ("usfast", "en-us+f4", 190, 65),
]
PER_COMMAND = 3


def synthesise(espeak: str, voice: str, wpm: int, pitch: int, text: str, tmp: Path) -> Audio:
    out = tmp / "say.wav"
    subprocess.run([espeak, "-v", voice, "-s", str(wpm), "-p", str(pitch), "-w", str(out), text], check=True)
    return read_wav(out).resampled(SAMPLE_RATE)


def trim(audio: Audio, margin_s: float = 0.1, threshold: float = 0.01) -> Audio:
    x = audio.samples
    loud = np.flatnonzero(np.abs(x) > threshold)
    if len(loud) == 0:
        return audio
    m = int(margin_s * audio.sample_rate)
    return Audio(x[max(0, loud[0] - m) : loud[-1] + m].copy(), audio.sample_rate, audio.source)


def degrade(audio: Audio, name: str, snr_range: tuple[float, float], seed: int = 0) -> tuple[Audio, float, float]:
    """Scale to a per-file peak level and add white noise at a per-file SNR (both seeded by ``name``)."""
    rng = np.random.default_rng(zlib.crc32(name.encode()) + seed)
    peak = float(rng.uniform(0.35, 0.8))
    snr_db = float(rng.uniform(*snr_range))
    x = audio.samples / max(1e-9, float(np.max(np.abs(audio.samples)))) * peak
    signal_rms = float(np.sqrt(np.mean(x**2)))
    noise = rng.normal(0.0, signal_rms / 10 ** (snr_db / 20), size=len(x))
    y = np.clip(x + noise, -1.0, 1.0).astype(np.float32)
    return Audio(y, audio.sample_rate, name), peak, snr_db


def planned_skills(text: str) -> list[str] | None:
    """The skills the offline planner gives ``text`` with the sim-expert library (None: refused)."""
    from planners.base import PlanError
    from planners.offline import OfflinePlanner
    from planners.spec import skill_names
    from skills.sim_experts import sim_expert_library

    try:
        plan = OfflinePlanner().plan(text, None, sim_expert_library())
    except PlanError:
        return None
    return skill_names(plan.tree)


def task_of(text: str) -> str | None:
    """What the planner reads in ``text``: its task or step kinds joined by ``+`` (None when refused)."""
    from planners.grammar import parse_instruction

    kinds = [i.kind for i in parse_instruction(text).intents]
    return "+".join(kinds) if kinds else None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=str(ROOT / "tests" / "data" / "voice"), help="output folder")
    parser.add_argument("--espeak", default=shutil.which("espeak-ng") or "/usr/bin/espeak-ng", help="espeak-ng binary")
    parser.add_argument("--snr-min", type=float, default=20.0, help="lowest signal-to-noise ratio, dB (default 20)")
    parser.add_argument("--snr-max", type=float, default=30.0, help="highest signal-to-noise ratio, dB (default 30)")
    parser.add_argument("--seed", type=int, default=0, help="varies levels and noise (default 0: the committed corpus)")
    parser.add_argument("--rate-scale", type=float, default=1.0, help="multiply every voice's speed (default 1)")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if not Path(args.espeak).exists():
        log.error("espeak-ng not found at %s (apt install espeak-ng); it is only needed to regenerate", args.espeak)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.wav"):
        old.unlink()
    entries: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (cid, text, spoken, expect) in enumerate(COMMANDS):
            skills = planned_skills(text)
            if (skills is None) != (expect == "refuse"):
                log.error(
                    "%s: the planner %s %r; fix the command list", cid, "refuses" if skills is None else "plans", text
                )
                return 1
            for k in range(PER_COMMAND):
                label, voice, wpm, pitch = VOICES[(i + k) % len(VOICES)]
                name = f"{cid}_{label}.wav"
                wpm = int(round(wpm * args.rate_scale))
                raw = trim(synthesise(args.espeak, voice, wpm, pitch, spoken or text, Path(tmp)))
                audio, peak, snr = degrade(raw, name, (args.snr_min, args.snr_max), args.seed)
                write_wav(out / name, audio)
                entries.append(
                    {
                        "file": name,
                        "text": text,
                        "spoken": spoken or text,
                        "expect": expect,
                        "task": task_of(text) if expect == "plan" else None,
                        "skills": skills,
                        "voice": voice,
                        "voice_label": label,
                        "speed_wpm": wpm,
                        "pitch": pitch,
                        "peak": round(peak, 3),
                        "snr_db": round(snr, 1),
                        "duration_s": round(audio.duration_s, 3),
                    }
                )
                log.info("%-40s %5.2f s  %s", name, audio.duration_s, voice)
    manifest = {
        "version": MANIFEST_VERSION,
        "sample_rate": SAMPLE_RATE,
        "generator": f"scripts/make_voice_corpus.py (espeak-ng, white noise {args.snr_min:g}-{args.snr_max:g} dB SNR)",
        "fields": {
            "text": "the instruction as written (what the planner gets from the keyboard)",
            "spoken": "what espeak-ng was given to say",
            "expect": "plan: the planner maps the text; refuse: it must not",
            "task": "the planner's task or step kinds in the text, joined by +",
            "skills": "the skills of the offline plan of the text (sim-expert library), null when refused",
        },
        "utterances": entries,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    total = sum((out / e["file"]).stat().st_size for e in entries)
    sys.stdout.write(
        f"{len(entries)} utterances, {len({e['voice'] for e in entries})} voices, "
        f"{sum(e['duration_s'] for e in entries):.0f} s of audio, {total / 1e6:.2f} MB in {out}\n"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
