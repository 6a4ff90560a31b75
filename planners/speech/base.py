"""What every speech recogniser is: ``transcribe(audio) -> Transcript``; and what a refusal says.

The speech front end turns audio into instruction text and nothing more: it knows no trees.
Whether a transcript is a command the robot can carry out is the planner's call; when it is
not (or the recogniser was unsure), the command is refused with what was heard and what the
robot can do, never executed as a guess.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from planners.base import PlanError
from planners.speech.errors import SpeechError as SpeechError

if TYPE_CHECKING:
    from planners.speech.audio import Audio


@dataclass
class Transcript:
    """What a recogniser heard.

    ``text`` is the instruction handed to the planner (spoken numbers written as digits, as the
    planner reads them); ``raw`` is the recogniser's own output. ``confidence`` is in [0, 1], or
    None when the backend gives no measure of it.
    """

    text: str
    confidence: float | None
    duration_s: float
    backend: str
    raw: str = ""
    source: str = ""
    """Where the audio came from: a file name, ``microphone``."""
    decode_s: float = 0.0
    """Seconds the recogniser took."""
    details: dict[str, Any] = field(default_factory=dict)

    def describe(self) -> str:
        """``'please clean up the trash' (confidence 0.71, 1.9 s of audio, pocketsphinx)``."""
        conf = "confidence unknown" if self.confidence is None else f"confidence {self.confidence:.2f}"
        return f"{self.text!r} ({conf}, {self.duration_s:.1f} s of audio, {self.backend})"

    def to_dict(self) -> dict[str, Any]:
        """The record that goes into the run summary and the transition log."""
        out = asdict(self)
        out["decode_s"] = round(self.decode_s, 4)
        out["duration_s"] = round(self.duration_s, 3)
        if self.confidence is not None:
            out["confidence"] = round(self.confidence, 4)
        return out


@runtime_checkable
class Recognizer(Protocol):
    """Anything that turns audio into a transcript: pocketsphinx, local whisper, an HTTP server."""

    name: str
    min_confidence: float
    """Transcripts below this are refused as unsure (``check_transcript``)."""

    def transcribe(self, audio: Audio) -> Transcript: ...


class NotUnderstood(PlanError):
    """A spoken command refused: nothing heard, heard without confidence, or heard but not plannable.

    The message says what was heard; ``abilities`` lists what the robot can do.
    """

    def __init__(
        self,
        message: str,
        transcript: Transcript | None = None,
        problems: list[str] | None = None,
        abilities: list[str] | None = None,
    ) -> None:
        self.transcript = transcript
        super().__init__(message, problems=problems, abilities=abilities)


def check_transcript(
    transcript: Transcript, min_confidence: float = 0.0, abilities: list[str] | None = None
) -> Transcript:
    """Refuse a transcript that is empty or below ``min_confidence``; otherwise return it."""
    if not transcript.text.strip():
        raise NotUnderstood(
            f"I heard nothing I could make out as a command in {transcript.duration_s:.1f} s of audio "
            f"({transcript.backend}); say it again, closer to the microphone",
            transcript=transcript,
            abilities=abilities,
        )
    if transcript.confidence is not None and transcript.confidence < min_confidence:
        raise NotUnderstood(
            f"I heard {transcript.describe()}, but I am not sure of it (confidence below {min_confidence:.2f}); "
            "say it again",
            transcript=transcript,
            abilities=abilities,
        )
    return transcript


def refusal(transcript: Transcript, error: PlanError) -> NotUnderstood:
    """The planner could not map what was heard: say what was heard, why not, and what the robot can do."""
    if isinstance(error, NotUnderstood):
        return error
    first = str(error.args[0]).split("\n", 1)[0] if error.args else str(error)
    return NotUnderstood(
        f"I heard {transcript.describe()} and will not act on it: {first}",
        transcript=transcript,
        problems=error.problems,
        abilities=error.abilities,
    )
