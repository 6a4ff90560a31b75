"""The offline default: pocketsphinx (CMU Sphinx) held to a grammar of the planner's own commands.

pocketsphinx ships its US-English acoustic model and dictionary and decodes on the CPU with no
network. Left open-vocabulary it hears short synthesised commands almost entirely wrong; held
to ``planners.speech.grammar.command_grammar`` it hears most of them right, and speech outside
the grammar usually yields no whole command at all, which is refused rather than guessed.

One utterance is decoded in up to three passes, all over the same audio, measured on the
committed corpus (``benchmarks/voice_accuracy.py``):

1. the feature normalisation (cepstral mean) is estimated from the utterance itself, twice, so a
   result depends on this audio only, never on what was decoded before (live CMN from the
   model's initial value lost a fifth of the commands);
2. the full grammar (up to ``max_requests`` requests joined by "then", "and", ...). When the
   decoder ends inside a command, typically having run on from a whole command into the trailing
   silence, a whole command followed only by connecting words ("open the left gripper and") is
   cut back to the command; otherwise the audio is decoded again with single requests only;
3. a rival check: the audio is decoded once more with a grammar that lacks the kinds of request
   just heard (the tasks or steps the planner will read in it). If that rival is a whole command
   whose acoustic log-likelihood comes close to (or beats) the first one's, the two readings
   mean different plans and the audio does not decide between them: the transcript is marked
   unsure (confidence 0) and refused. This is what keeps wrong plans from being executed.

``confidence`` is the mean word posterior (from the decoder's lattice), capped by the rival
margin mapped to [0, 1] (0 below ``min_margin``); ``details`` keeps the words, the rival and the margin.
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from planners.speech.audio import SAMPLE_RATE, Audio
from planners.speech.base import SpeechError, Transcript
from planners.speech.grammar import FUNCTION_WORDS, GRAMMAR_NAME, CommandGrammar, command_grammar, spoken_to_text
from skills.library import SkillLibrary

log = logging.getLogger(__name__)

FRAMES_PER_SECOND = 100
INSTALL_HINT = "pip install 'robomatch-bt[voice]' (or: pip install pocketsphinx)"
_ALT = re.compile(r"\(\d+\)$")


@dataclass(frozen=True)
class _Word:
    text: str
    posterior: float
    start_frame: int
    end_frame: int


@dataclass(frozen=True)
class _Pass:
    """One decoding pass: the hypothesis, its words, its acoustic log-likelihood, whether it is whole."""

    raw: str
    words: tuple[_Word, ...]
    loglik: float
    whole: bool


class PocketSphinxRecognizer:
    """Grammar-constrained pocketsphinx: audio -> a transcript in the planner's vocabulary.

    Args:
        library: the skill library; the grammar covers only what it can do (None: everything
            the offline planner knows).
        grammar: a ready grammar instead of building one from ``library``.
        model_dir: an acoustic model directory (default: the one pocketsphinx ships).
        dictionary: a pronunciation dictionary (default: the one shipped with the model).
        lead_pad_s, trail_pad_s: silence added around the audio before decoding.
        block_samples: how many samples go to the decoder per call (streaming).
        min_confidence: transcripts below this are refused as unsure.
        min_margin: the rival check's threshold, in acoustic log-likelihood per frame; a rival
            within it makes the transcript unsure. 0 turns the rival check off.
        options: further pocketsphinx configuration (``beam``, ``wbeam``, ...).
    """

    name = "pocketsphinx"

    def __init__(
        self,
        library: SkillLibrary | None = None,
        grammar: CommandGrammar | None = None,
        *,
        model_dir: str | Path | None = None,
        dictionary: str | Path | None = None,
        lead_pad_s: float = 0.3,
        trail_pad_s: float = 0.5,
        block_samples: int = 4096,
        min_confidence: float = 0.2,
        min_margin: float = 0.3,
        **options: Any,
    ) -> None:
        try:
            import pocketsphinx
        except ImportError:
            raise SpeechError(f"pocketsphinx is not installed: {INSTALL_HINT}") from None
        self.lead_pad_s = float(lead_pad_s)
        self.trail_pad_s = float(trail_pad_s)
        self.block_samples = max(256, int(block_samples))
        self.min_confidence = float(min_confidence)
        self.min_margin = float(min_margin)
        config: dict[str, Any] = {"samprate": SAMPLE_RATE, "loglevel": "FATAL", **options}
        if model_dir is not None:
            config["hmm"] = str(model_dir)
        if dictionary is not None:
            config["dict"] = str(dictionary)
        try:
            self._decoder = pocketsphinx.Decoder(**config)
        except (RuntimeError, ValueError) as exc:
            raise SpeechError(f"pocketsphinx would not start with {config}: {exc}") from None
        full = grammar if grammar is not None else command_grammar(library)
        known = self._pronounce(sorted(full.words()))
        self.grammar = full.restricted(known.__contains__)
        self.jsgf = self.grammar.to_jsgf()
        self._searches: dict[tuple[str, ...], tuple[str, CommandGrammar]] = {}
        self._lock = threading.Lock()
        self._cmn0 = self._decoder.get_cmn(False)
        self._search(("full",), self.grammar)
        self._cmn_search = f"{GRAMMAR_NAME}_cmn"
        self._decoder.add_jsgf_string(self._cmn_search, f"#JSGF V1.0;\ngrammar cmn;\npublic <cmn> = {min(known)};\n")
        log.info(
            "pocketsphinx ready: %d grammar words (%d not pronounceable, left out)",
            len(known),
            len(full.words()) - len(known),
        )

    def __repr__(self) -> str:
        return f"PocketSphinxRecognizer(words={len(self.grammar.words())}, min_confidence={self.min_confidence})"

    # -- vocabulary -----------------------------------------------------------------------------
    def _pronounce(self, words: list[str]) -> set[str]:
        """The words the dictionary can say; compounds ("workpiece") and plurals are added from their parts."""
        d = self._decoder
        known: set[str] = set()
        for w in words:
            if d.lookup_word(w) is not None:
                known.add(w)
                continue
            phones = self._compose(w)
            if phones is None:
                continue
            try:
                d.add_word(w, phones, update=False)
            except RuntimeError:
                continue
            known.add(w)
        return known

    def _compose(self, word: str, depth: int = 0) -> str | None:
        """Phones for an unknown word: a plural of a known (or composable) word, or two known words."""
        d = self._decoder
        if depth > 1:
            return None
        if word.endswith("s"):
            base = d.lookup_word(word[:-1]) or self._compose(word[:-1], depth + 1)
            if base is None and word.endswith("es"):
                base = d.lookup_word(word[:-2]) or self._compose(word[:-2], depth + 1)
                if base is not None:
                    return f"{base} IH Z"
            if base is not None:
                return f"{base} {'S' if base.split()[-1] in ('P', 'T', 'K', 'F', 'TH') else 'Z'}"
        for k in range(3, len(word) - 2):
            head, tail = d.lookup_word(word[:k]), d.lookup_word(word[k:])
            if head is not None and tail is not None:
                return f"{head} {tail}"
        return None

    def _search(self, key: tuple[str, ...], grammar: CommandGrammar) -> tuple[str, CommandGrammar]:
        """A named decoder search for ``grammar`` (compiled once, cached by ``key``)."""
        if key not in self._searches:
            name = GRAMMAR_NAME if key == ("full",) else f"{GRAMMAR_NAME}_{len(self._searches)}"
            try:
                self._decoder.add_jsgf_string(name, grammar.to_jsgf())
            except RuntimeError as exc:
                raise SpeechError(f"pocketsphinx rejected the command grammar: {exc}") from None
            self._searches[key] = (name, grammar)
        return self._searches[key]

    def _rival(self, kinds: frozenset[str]) -> tuple[str, CommandGrammar] | None:
        """The search of every command with none of ``kinds`` (None when nothing else is left)."""
        rest = self.grammar.variant(exclude=kinds, solo=False)
        if not rest.kinds:
            return None
        return self._search(("without", *sorted(kinds)), rest)

    # -- decoding -------------------------------------------------------------------------------
    def _utterance_cmn(self, pcm: bytes) -> Any:
        """The cepstral mean of this utterance (two feature-only passes from the model's initial value).

        The decoder still searches the buffered frames at the end of a feature-only pass, so these
        passes run against a one-word grammar, which costs a fraction of a real decode.
        """
        d = self._decoder
        d.activate_search(self._cmn_search)
        d.set_cmn(self._cmn0)
        cmn = self._cmn0
        for _ in range(2):
            d.start_utt()
            d.process_raw(pcm, no_search=True, full_utt=False)
            cmn = d.get_cmn(True)
            d.end_utt()
            d.set_cmn(cmn)
        return cmn

    def _decode(self, pcm: bytes, search: tuple[str, CommandGrammar], cmn: Any) -> _Pass:
        d = self._decoder
        d.activate_search(search[0])
        d.set_cmn(cmn)
        d.start_utt()
        step = 2 * self.block_samples
        for k in range(0, len(pcm), step):
            d.process_raw(pcm[k : k + step], no_search=False, full_utt=False)
        d.end_utt()
        hyp = d.hyp()
        if hyp is None:
            return _Pass("", (), -math.inf, False)
        segments = list(d.seg() or [])
        raw = " ".join(hyp.hypstr.split())
        loglik = float(sum(math.log(max(float(s.ascore), 1e-300)) for s in segments))
        words = tuple(
            _Word(_ALT.sub("", s.word), float(s.prob), int(s.start_frame), int(s.end_frame))
            for s in segments
            if not _filler(_ALT.sub("", s.word))
        )
        return _Pass(raw, words, loglik, bool(raw) and search[1].accepts(raw))

    def _cut_back(self, heard: _Pass) -> _Pass:
        """A whole command followed only by connecting words ("open the left gripper and"), cut back to it.

        The decoder sometimes runs on from the end of a command into the trailing silence and
        stops inside the grammar. Words such as "and", "then", "the" request nothing, so the
        command before them is what was said; anything else after it is left to the next pass.
        """
        tokens = heard.raw.split()
        k = self.grammar.longest_command(heard.raw)
        if k == 0 or k >= len(tokens) or any(t not in FUNCTION_WORDS for t in tokens[k:]):
            return heard
        kept = " ".join(tokens[:k])
        log.info("pocketsphinx ran past the command into %r; keeping %r", " ".join(tokens[k:]), kept)
        return _Pass(kept, heard.words[:k], heard.loglik, True)

    def transcribe(self, audio: Audio) -> Transcript:
        """Decode ``audio`` against the grammar; an empty ``text`` when no whole command fits."""
        from planners.grammar import parse_instruction

        started = time.perf_counter()
        audio = audio.resampled(SAMPLE_RATE)
        padded = audio.padded(self.lead_pad_s, self.trail_pad_s)
        pcm = padded.pcm16()
        frames = max(1, int(padded.duration_s * FRAMES_PER_SECOND))
        details: dict[str, Any] = {}
        with self._lock:
            cmn = self._utterance_cmn(pcm)
            best = self._decode(pcm, self._searches[("full",)], cmn)
            if best.raw and not best.whole:
                details["partial"] = best.raw
                best = self._cut_back(best)
            if best.raw and not best.whole:
                log.info("pocketsphinx stopped inside a command (%r); decoding single requests", best.raw)
                best = self._decode(pcm, self._search(("single",), self.grammar.variant(max_requests=1)), cmn)
                if not best.whole:
                    details["partial_single"] = best.raw
            margin = math.inf
            if best.whole and self.min_margin > 0:
                kinds = frozenset(i.kind for i in parse_instruction(spoken_to_text(best.raw)).intents)
                search = self._rival(kinds)
                rival = self._decode(pcm, search, cmn) if search is not None else None
                if rival is not None and rival.whole:
                    margin = (best.loglik - rival.loglik) / frames
                    details["rival"] = rival.raw
                    details["margin"] = round(margin, 3)
        text = spoken_to_text(best.raw) if best.whole else ""
        confidence = 0.0
        if best.whole:
            posterior = float(np.mean([w.posterior for w in best.words])) if best.words else 0.0
            confidence = min(1.0, max(0.0, posterior), _margin_confidence(margin, self.min_margin))
        details["words"] = [{"word": w.text, "posterior": round(w.posterior, 4)} for w in best.words]
        elapsed = time.perf_counter() - started
        log.info(
            "pocketsphinx heard %r (confidence %.2f%s) in %.2f s",
            text,
            confidence,
            f", rival {details['rival']!r} at margin {margin:.2f}" if "rival" in details else "",
            elapsed,
        )
        return Transcript(
            text=text,
            confidence=confidence,
            duration_s=audio.duration_s,
            backend=self.name,
            raw=best.raw if best.whole else "",
            source=audio.source,
            decode_s=elapsed,
            details=details,
        )


def _margin_confidence(margin: float, threshold: float) -> float:
    """The rival margin as a confidence: 0 below ``threshold``, 0.5 at it, 1 from twice it."""
    if threshold <= 0 or math.isinf(margin):
        return 1.0
    return 0.0 if margin < threshold else min(1.0, margin / (2 * threshold))


def _filler(word: str) -> bool:
    return word.startswith(("<", "[", "+")) or word in ("<s>", "</s>")
