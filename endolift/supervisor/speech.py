"""Simulated speech for the trigger supervisor: scripted utterances, an ASR-style channel
(character errors and a noisy confidence, seeded) and the asymmetric two-stage intent
path of the paper.

Stage 1 spots urgent keywords in the streaming partial hypothesis, which holds each
word (or hanzi) `partial_latency_s` after it starts, with a low confidence floor and
fuzzy matching: high recall, because
missing "stop" is the costly error. Stage 2 waits for the final hypothesis and accepts
KEEP_FORWARD only at high confidence with a close match and no urgent word in it; the
supervisor then still needs normalized physiology inside a confirmation window.
English and Chinese phrases are both understood."""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass

import numpy as np

URGENT_PHRASES = ("stop", "pull back", "retract", "back out", "withdraw", "abort", "come out",
                  "停", "停下", "后退", "退回", "撤回", "拔出", "退出")
KEEP_FORWARD_PHRASES = ("keep forward", "keep going", "keep going forward", "continue forward", "go forward",
                        "carry on", "proceed", "继续前进", "继续", "往前走", "前进")

URGENT, KEEP_FORWARD = "URGENT", "KEEP_FORWARD"
_CJK = re.compile(r"[\u4e00-\u9fff]")


@dataclass(frozen=True)
class Utterance:
    t_s: float                 # speech onset, session seconds
    text: str                  # what was said
    confidence: float = 0.95   # how clearly (the ASR's confidence before channel noise)

    def duration_s(self, cfg: "SpeechConfig") -> float:
        """Speaking time: CJK characters and latin words each take one syllable slot."""
        return max(len(speech_units(self.text)), 1) * cfg.seconds_per_unit


@dataclass(frozen=True)
class SpeechConfig:
    seconds_per_unit: float = 0.25     # per latin word or CJK character
    partial_latency_s: float = 0.30    # a unit's onset -> it is in the partial hypothesis (stage 1)
    final_latency_s: float = 0.40      # end of speech -> final hypothesis (stage 2)
    char_error_rate: float = 0.03      # ASR character substitutions/deletions
    confidence_sd: float = 0.03        # noise on the reported confidence
    urgent_min_confidence: float = 0.30
    urgent_min_match: float = 0.70     # fuzzy match ratio for an urgent phrase
    keep_min_confidence: float = 0.85
    keep_min_match: float = 0.90


@dataclass(frozen=True)
class Hypothesis:
    heard: str
    confidence: float


def transcribe(utt: Utterance, cfg: SpeechConfig, rng: np.random.Generator) -> Hypothesis:
    """The channel: each character is dropped or replaced with probability
    char_error_rate; the confidence gets Gaussian noise and falls 0.1 per error."""
    letters = "abcdefghijklmnopqrstuvwxyz"
    hanzi = "的了是不在有这个我们"          # frequent characters an ASR substitutes
    out, errors = [], 0
    for ch in utt.text:
        r = rng.random()
        if ch.strip() and r < cfg.char_error_rate / 2:
            errors += 1                                   # dropped
        elif ch.strip() and r < cfg.char_error_rate:
            errors += 1
            pool = hanzi if _CJK.match(ch) else letters
            out.append(pool[rng.integers(len(pool))])
        else:
            out.append(ch)
    conf = utt.confidence + cfg.confidence_sd * rng.standard_normal() - 0.1 * errors
    return Hypothesis("".join(out), float(np.clip(conf, 0.0, 1.0)))


def speech_units(text: str) -> list[str]:
    """Latin words and CJK characters, in order: the units speech and partials advance by."""
    return re.findall(r"[A-Za-z']+|[\u4e00-\u9fff]", text)


def _match(heard: str, phrase: str) -> float:
    """Best difflib ratio of `phrase` against same-length windows of `heard` (words for
    latin phrases, characters for Chinese ones)."""
    if _CJK.search(phrase):
        chars = "".join(_CJK.findall(heard))
        n = len(phrase)
        windows = [chars[i:i + n] for i in range(max(len(chars) - n + 1, 1))]
    else:
        words = re.findall(r"[a-z']+", heard.lower())
        n = len(phrase.split())
        windows = [" ".join(words[i:i + n]) for i in range(max(len(words) - n + 1, 1))]
    return max(difflib.SequenceMatcher(None, w, phrase).ratio() for w in windows)


def best_match(heard: str, phrases: tuple[str, ...]) -> tuple[str, float]:
    scores = [(p, _match(heard, p)) for p in phrases]
    return max(scores, key=lambda s: s[1])


def urgent_intent(hyp: Hypothesis, cfg: SpeechConfig) -> tuple[bool, str, float]:
    """Stage 1: is there an urgent phrase in the partial hypothesis?"""
    phrase, score = best_match(hyp.heard, URGENT_PHRASES)
    return hyp.confidence >= cfg.urgent_min_confidence and score >= cfg.urgent_min_match, phrase, score


def keep_forward_intent(hyp: Hypothesis, cfg: SpeechConfig) -> tuple[bool, str, float]:
    """Stage 2: a clear, confident KEEP_FORWARD with no urgent phrase in it."""
    phrase, score = best_match(hyp.heard, KEEP_FORWARD_PHRASES)
    urgent, _, _ = urgent_intent(hyp, cfg)
    ok = hyp.confidence >= cfg.keep_min_confidence and score >= cfg.keep_min_match and not urgent
    return ok, phrase, score
