"""Capturing one spoken command: voice-activity endpointing or push-to-talk, from any block source.

``Endpointer`` is fed blocks of samples and decides where the utterance starts and ends: the
noise floor is learnt from the first blocks, speech starts when the level stays a margin above
it for ``start_s``, and ends after ``end_silence_s`` below it (or at ``max_s``); ``pre_roll_s``
of audio before the start is kept, so a soft first consonant survives. ``listen`` runs it over
a block source: the microphone (``microphone_blocks``, through the optional ``sounddevice``
package: ``pip install 'robomatch-bt[voice]'`` plus the PortAudio library) or any iterable of
sample blocks, e.g. a WAV file cut into blocks in a test. In push-to-talk mode a ``wait`` callable
marks start and stop (the CLI waits for Enter); this module never prints.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from planners.speech.audio import SAMPLE_RATE, Audio
from planners.speech.base import SpeechError

log = logging.getLogger(__name__)

LISTEN_HINT = "pip install 'robomatch-bt[voice]' (or: pip install sounddevice) and the PortAudio library (e.g. apt install libportaudio2)"


class Endpointer:
    """Finds one utterance in a stream of blocks by level against the learnt noise floor."""

    def __init__(
        self,
        sample_rate: int = SAMPLE_RATE,
        *,
        frame_s: float = 0.02,
        start_s: float = 0.1,
        end_silence_s: float = 0.8,
        pre_roll_s: float = 0.3,
        max_s: float = 10.0,
        margin_db: float = 12.0,
        min_level: float = 0.003,
        calibrate_s: float = 0.25,
    ) -> None:
        self.sample_rate = int(sample_rate)
        self.frame = max(1, int(round(frame_s * sample_rate)))
        self.start_frames = max(1, int(round(start_s / frame_s)))
        self.end_frames = max(1, int(round(end_silence_s / frame_s)))
        self.pre_roll_frames = max(0, int(round(pre_roll_s / frame_s)))
        self.max_frames = max(1, int(round(max_s / frame_s)))
        self.margin = 10 ** (margin_db / 20)
        self.min_level = float(min_level)
        self.calibrate_frames = max(1, int(round(calibrate_s / frame_s)))
        self._pending = np.zeros(0, np.float32)
        self._floor: list[float] = []
        self._recent: deque[NDArray[np.float32]] = deque(maxlen=self.pre_roll_frames + self.start_frames)
        self._speech: list[NDArray[np.float32]] = []
        self._loud_run = 0
        self._quiet_run = 0
        self.started = False
        self.done = False
        self.timed_out = False

    @property
    def threshold(self) -> float:
        floor = float(np.median(self._floor)) if self._floor else 0.0
        return max(self.min_level, floor * self.margin)

    def feed(self, block: NDArray[np.floating]) -> bool:
        """Take more samples; True once the utterance has ended (later blocks are ignored)."""
        if self.done:
            return True
        x = np.concatenate([self._pending, np.asarray(block, dtype=np.float32).reshape(-1)])
        n = len(x) // self.frame
        self._pending = x[n * self.frame :]
        for k in range(n):
            self._frame(x[k * self.frame : (k + 1) * self.frame])
            if self.done:
                break
        return self.done

    def _frame(self, f: NDArray[np.float32]) -> None:
        level = float(np.sqrt(np.mean(np.square(f, dtype=np.float64))))
        if not self.started:
            if len(self._floor) < self.calibrate_frames:
                self._floor.append(level)
                self._recent.append(f)
                return
            self._recent.append(f)
            self._loud_run = self._loud_run + 1 if level > self.threshold else 0
            if self._loud_run >= self.start_frames:
                self.started = True
                self._speech = list(self._recent)
                self._quiet_run = 0
                log.debug("speech started (level %.4f over threshold %.4f)", level, self.threshold)
            else:
                self._floor.append(level)
                self._floor = self._floor[-200:]
            return
        self._speech.append(f)
        self._quiet_run = 0 if level > self.threshold else self._quiet_run + 1
        if self._quiet_run >= self.end_frames:
            self.done = True
        elif len(self._speech) >= self.max_frames:
            self.done = self.timed_out = True

    def audio(self, source: str = "microphone") -> Audio:
        """The utterance found so far (pre-roll and the closing silence included)."""
        if not self._speech:
            return Audio(np.zeros(0, np.float32), self.sample_rate, source)
        return Audio(np.concatenate(self._speech).astype(np.float32), self.sample_rate, source)


def microphone_blocks(
    sample_rate: int = SAMPLE_RATE, block_s: float = 0.03, device: int | str | None = None
) -> Iterator[NDArray[np.float32]]:
    """Blocks of mono float32 samples from the default (or ``device``) input, until closed."""
    try:
        import sounddevice as sd
    except (ImportError, OSError) as exc:
        raise SpeechError(f"no microphone access ({exc}): {LISTEN_HINT}") from None
    blocks: queue.Queue[NDArray[np.float32]] = queue.Queue(maxsize=1000)

    def callback(indata: Any, frames: int, time_info: Any, status: Any) -> None:
        if status:
            log.warning("microphone: %s", status)
        try:
            blocks.put_nowait(np.array(indata[:, 0], dtype=np.float32))
        except queue.Full:
            log.warning("microphone: dropped a block (the consumer is too slow)")

    try:
        stream = sd.InputStream(
            samplerate=sample_rate,
            channels=1,
            dtype="float32",
            blocksize=int(sample_rate * block_s),
            device=device,
            callback=callback,
        )
    except Exception as exc:  # PortAudioError and friends
        raise SpeechError(f"cannot open the microphone: {exc}") from None
    with stream:
        while True:
            try:
                yield blocks.get(timeout=2.0)
            except queue.Empty:
                raise SpeechError("the microphone delivered no audio for 2 s") from None


def listen(
    source: Iterable[NDArray[np.floating]] | None = None,
    *,
    mode: Literal["vad", "push-to-talk"] = "vad",
    sample_rate: int = SAMPLE_RATE,
    max_s: float = 10.0,
    wait: Callable[[str], None] | None = None,
    endpointer: Endpointer | None = None,
    device: int | str | None = None,
) -> Audio:
    """One spoken command from ``source`` (default: the microphone).

    ``vad``: from the first speech to the first long pause (``Endpointer``). ``push-to-talk``:
    ``wait("start")`` returns when the speaker starts (the CLI: Enter pressed), recording runs
    until ``wait("stop")`` returns on a second thread (Enter again) or ``max_s`` passes.
    """
    blocks = iter(source) if source is not None else microphone_blocks(sample_rate, device=device)
    if mode == "push-to-talk":
        return _push_to_talk(blocks, sample_rate, max_s, wait)
    ep = endpointer or Endpointer(sample_rate, max_s=max_s)
    for block in blocks:
        if ep.feed(block):
            break
    _close(blocks)
    if not ep.started:
        raise SpeechError(f"heard no speech (level never rose {20 * np.log10(ep.margin):.0f} dB over the noise)")
    if ep.timed_out:
        log.warning("stopped listening after %.0f s without a pause", max_s)
    return ep.audio("microphone" if source is None else "stream")


def _push_to_talk(
    blocks: Iterator[NDArray[np.floating]], sample_rate: int, max_s: float, wait: Callable[[str], None] | None
) -> Audio:
    if wait is None:
        raise SpeechError("push-to-talk needs a wait(event) callable that returns on 'start' and on 'stop'")
    wait("start")
    stop = threading.Event()

    def released() -> None:
        wait("stop")
        stop.set()

    waiter = threading.Thread(target=released, name="push-to-talk", daemon=True)
    waiter.start()
    kept: list[NDArray[np.float32]] = []
    total = 0
    for block in blocks:
        b = np.asarray(block, dtype=np.float32).reshape(-1)
        kept.append(b)
        total += len(b)
        if stop.is_set() or total >= max_s * sample_rate:
            break
    _close(blocks)
    if not kept:
        raise SpeechError("push-to-talk recorded nothing")
    return Audio(np.concatenate(kept), sample_rate, "microphone")


def _close(blocks: Iterator[Any]) -> None:
    close = getattr(blocks, "close", None)
    if callable(close):
        close()
