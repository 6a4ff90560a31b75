"""The offline speech front end on real audio: the committed espeak-ng corpus through real pocketsphinx.

Also the parts around it that need no decoder: the corpus and its manifest, WAV reading, the
command grammar (every sentence it can produce is one the planner maps), spoken numbers, the
microphone endpointer fed from a WAV file, and the refusal messages.
"""

from __future__ import annotations

import json
import random
import threading
import wave
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from planners.base import PlanError
from planners.offline import OfflinePlanner
from planners.spec import skill_names
from planners.speech import (
    Audio,
    Endpointer,
    NotUnderstood,
    SpeechError,
    Transcript,
    check_transcript,
    command_grammar,
    listen,
    read_wav,
    refusal,
    spoken_to_text,
    write_wav,
)
from skills.library import SkillLibrary
from skills.sim_experts import sim_expert_library

VOICE = Path(__file__).parent / "data" / "voice"
MANIFEST = json.loads((VOICE / "manifest.json").read_text())
ENTRIES = {e["file"]: e for e in MANIFEST["utterances"]}


@pytest.fixture(scope="module")
def library() -> SkillLibrary:
    return sim_expert_library()


def _plan(text: str, library: SkillLibrary) -> list[str] | None:
    try:
        return skill_names(OfflinePlanner().plan(text, None, library).tree)
    except PlanError:
        return None


# -- the corpus -----------------------------------------------------------------------------------


def test_the_corpus_is_small_16k_mono_16bit_and_covers_every_task() -> None:
    entries = MANIFEST["utterances"]
    assert MANIFEST["version"] == 1 and len(entries) >= 40
    assert len({e["voice"] for e in entries}) >= 3 and len({e["speed_wpm"] for e in entries}) >= 3
    tasks = {t for e in entries if e["task"] for t in e["task"].split("+")}
    assert {"clean_trash", "transfer_cube", "insertion", "wipe_table", "deliver_tool", "sort_workpiece"} <= tasks
    total = 0
    for e in entries:
        path = VOICE / e["file"]
        total += path.stat().st_size
        with wave.open(str(path)) as w:
            assert (w.getframerate(), w.getnchannels(), w.getsampwidth()) == (16000, 1, 2), e["file"]
            assert w.getnframes() / 16000 == pytest.approx(e["duration_s"], abs=1e-3)
    assert total < 5_000_000
    assert sorted(p.name for p in VOICE.glob("*.wav")) == sorted(ENTRIES)


def test_the_manifest_plans_are_what_the_planner_makes_of_the_text(library: SkillLibrary) -> None:
    for e in MANIFEST["utterances"]:
        assert _plan(e["text"], library) == e["skills"], e["file"]
        assert (e["skills"] is None) == (e["expect"] == "refuse")


def test_wav_round_trip_resampling_and_bad_files(tmp_path: Path) -> None:
    t = np.arange(44100) / 44100
    tone = Audio((0.5 * np.sin(2 * np.pi * 440 * t)).astype(np.float32), 44100, "tone")
    back = read_wav(write_wav(tmp_path / "a.wav", tone.resampled(16000)))
    assert back.sample_rate == 16000 and back.duration_s == pytest.approx(1.0, abs=1e-3)
    assert back.rms() == pytest.approx(0.5 / np.sqrt(2), rel=0.02)
    (tmp_path / "b.wav").write_bytes(b"not a wav file at all")
    with pytest.raises(SpeechError, match="expected uncompressed PCM WAV"):
        read_wav(tmp_path / "b.wav")
    with pytest.raises(SpeechError, match="no audio file"):
        read_wav(tmp_path / "missing.wav")


# -- the grammar ----------------------------------------------------------------------------------


def test_every_sentence_of_the_grammar_is_a_command_the_planner_maps(library: SkillLibrary) -> None:
    grammar = command_grammar(library)
    rng = random.Random(7)
    for _ in range(150):
        sentence = grammar.sample(rng)
        assert grammar.accepts(sentence)
        assert _plan(spoken_to_text(sentence), library) is not None, sentence


def test_the_grammar_holds_only_what_the_library_can_do() -> None:
    trash_only = command_grammar(sim_expert_library(["clean_trash"]))
    assert trash_only.accepts("please clean up the trash")
    assert not trash_only.accepts("insert the peg into the socket")
    assert "insertion" not in trash_only.kinds
    jsgf = trash_only.to_jsgf()
    assert jsgf.startswith("#JSGF V1.0;") and "public <command>" in jsgf


def test_cut_off_hypotheses_are_not_commands(library: SkillLibrary) -> None:
    grammar = command_grammar(library)
    assert not grammar.accepts("please")
    assert not grammar.accepts("open the left gripper and")
    assert grammar.longest_command("open the left gripper and") == 4


@pytest.mark.parametrize(
    ("spoken", "text"),
    [
        ("drive to x one point five y minus zero point five", "drive to x 1.5 y -0.5"),
        ("go to x twenty two y three facing ninety degrees", "go to x 22 y 3 facing 90 degrees"),
        ("pick one up and throw it away", "pick one up and throw it away"),
    ],
)
def test_spoken_numbers_become_digits(spoken: str, text: str) -> None:
    assert spoken_to_text(spoken) == text


# -- pocketsphinx on the corpus -------------------------------------------------------------------


@pytest.fixture(scope="module")
def sphinx(library: SkillLibrary) -> Any:
    pytest.importorskip("pocketsphinx")
    from planners.speech import PocketSphinxRecognizer

    return PocketSphinxRecognizer(library)


@pytest.mark.parametrize(
    "name", ["clean_trash_please_us.wav", "deliver_tool_tools_usm.wav", "compose_wipe_then_home_usfast.wav"]
)
def test_corpus_commands_are_heard_and_give_the_texts_plan(sphinx: Any, library: SkillLibrary, name: str) -> None:
    entry = ENTRIES[name]
    t = sphinx.transcribe(read_wav(VOICE / name))
    assert t.backend == "pocketsphinx" and t.duration_s == pytest.approx(entry["duration_s"], abs=1e-3)
    assert t.confidence is not None and t.confidence >= sphinx.min_confidence, t.details
    check_transcript(t, sphinx.min_confidence)
    assert _plan(t.text, library) == entry["skills"], t.text


def test_speech_the_planner_cannot_do_is_not_heard_as_a_command(sphinx: Any) -> None:
    t = sphinx.transcribe(read_wav(VOICE / "refuse_coffee_us.wav"))
    assert t.text == ""
    with pytest.raises(NotUnderstood, match="heard nothing"):
        check_transcript(t, sphinx.min_confidence, ["clean up the trash"])


def test_a_decode_does_not_depend_on_what_was_decoded_before(sphinx: Any) -> None:
    audio = read_wav(VOICE / "step_home_arms_usm.wav")
    first = sphinx.transcribe(audio)
    sphinx.transcribe(read_wav(VOICE / "refuse_window_us.wav"))
    again = sphinx.transcribe(audio)
    assert first.text == again.text == "home the arms"
    assert first.confidence == again.confidence


def test_silence_is_heard_as_nothing(sphinx: Any) -> None:
    quiet = Audio(np.random.default_rng(0).normal(0, 1e-3, 16000).astype(np.float32), 16000, "silence")
    assert sphinx.transcribe(quiet).text == ""


# -- refusals ---------------------------------------------------------------------------------------


def _transcript(text: str, confidence: float | None = 0.9) -> Transcript:
    return Transcript(text=text, confidence=confidence, duration_s=1.2, backend="test", source="x.wav")


def test_an_unmappable_transcript_is_refused_with_what_was_heard_and_what_the_robot_can_do(
    library: SkillLibrary,
) -> None:
    planner = OfflinePlanner()
    heard = _transcript("make me a cup of coffee")
    with pytest.raises(PlanError) as info:
        planner.plan(heard.text, None, library)
    refused = refusal(heard, info.value)
    message = str(refused)
    assert "I heard 'make me a cup of coffee'" in message and "will not act on it" in message
    assert "What I can do:" in message and "clean up the trash" in message
    assert refused.transcript is heard and refused.abilities


def test_an_unsure_transcript_is_refused() -> None:
    with pytest.raises(NotUnderstood, match="not sure"):
        check_transcript(_transcript("wipe the table", 0.1), 0.2)
    assert check_transcript(_transcript("wipe the table", None), 0.2).text == "wipe the table"


# -- listening --------------------------------------------------------------------------------------


def _blocks(audio: Audio, lead_s: float = 0.5, trail_s: float = 1.5, block: int = 480) -> list[np.ndarray]:
    rng = np.random.default_rng(1)
    x = np.concatenate(
        [
            rng.normal(0, 2e-3, int(lead_s * 16000)),
            audio.samples,
            rng.normal(0, 2e-3, int(trail_s * 16000)),
        ]
    ).astype(np.float32)
    return [x[k : k + block] for k in range(0, len(x), block)]


def test_voice_activity_endpointing_finds_the_utterance() -> None:
    audio = read_wav(VOICE / "wipe_table_wipe_usm.wav")
    got = listen(_blocks(audio), mode="vad", endpointer=Endpointer(end_silence_s=0.6))
    # the speech plus the pre-roll and the closing pause, not the whole stream
    assert audio.duration_s < got.duration_s < audio.duration_s + 1.2


def test_push_to_talk_records_between_the_two_presses() -> None:
    audio = read_wav(VOICE / "wipe_table_wipe_usm.wav")
    released = threading.Event()
    got = listen(
        _blocks(audio),
        mode="push-to-talk",
        wait=lambda event: None if event == "start" else released.wait(5),
        max_s=1.0,
    )
    released.set()
    assert got.duration_s == pytest.approx(1.0, abs=0.05)
    with pytest.raises(SpeechError, match="heard no speech"):
        listen([np.zeros(480, np.float32)] * 100, mode="vad")


def test_without_sounddevice_the_microphone_says_how_to_install_it(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "sounddevice", None)
    with pytest.raises(SpeechError, match=r"pip install 'robomatch-bt\[voice\]'"):
        listen(mode="vad")
