"""The instruction-conditioning pool of the paper: 40 forward and 40 retraction
paraphrases (English and Chinese) with on-the-fly perturbations (typos, ASR-style
noise, fillers), optional distractors (a clause about the scene or the patient, or the
other mode negated, around the command) and word dropout; the held-out commands instruction
generalization is evaluated on, and a selection set to choose settings on (never trained on)."""

from __future__ import annotations

import numpy as np

FORWARD = [
    "forward navigation", "normal navigation", "advance the scope", "move forward", "go forward",
    "continue forward", "keep advancing", "push the endoscope in", "insert further", "navigate forward",
    "proceed deeper", "advance along the lumen", "follow the lumen forward", "keep going in", "move ahead slowly",
    "continue the insertion", "go deeper into the lumen", "advance toward the target", "carry on forward",
    "resume forward navigation", "drive forward", "steer forward along the lumen", "feed the scope in",
    "advance carefully", "keep navigating forward",
    "向前推进", "继续前进", "向前导航", "继续插入", "往里走", "慢慢向前", "沿着管腔前进", "继续推进内镜",
    "前进", "向目标前进", "继续深入", "正常导航", "往前推", "保持前进", "恢复前进",
]
RETRACT = [
    "urgent retraction", "retract now", "pull back", "pull the scope out", "withdraw the endoscope",
    "back out immediately", "retract the scope", "stop and withdraw", "come back out", "reverse out now",
    "emergency withdrawal", "pull out right away", "get out now", "withdraw quickly", "back up",
    "retreat immediately", "take the scope out", "abort and retract", "pull back to the start",
    "remove the endoscope now", "withdraw to the entry", "retract urgently", "evacuate the scope",
    "back off now", "undo the insertion",
    "紧急撤回", "立即后退", "马上拔出", "撤回内镜", "往回退", "快速退出", "停止并撤回", "后撤", "立刻拉回",
    "紧急退镜", "退回起点", "马上退出来", "中止并后退", "赶紧撤出", "把内镜拉出来",
]
assert len(FORWARD) == 40 and len(RETRACT) == 40

# held out: 12 English paraphrases, 8 Chinese, 8 oral, 10 noisy / ASR, 6 long with distractors
HELD_OUT = {
    "english": [("advance further in", "advance"), ("continue moving forward", "advance"),
                ("go on ahead", "advance"), ("push forward gently", "advance"), ("navigate deeper", "advance"),
                ("proceed forward", "advance"), ("withdraw now", "retract"), ("retract immediately", "retract"),
                ("pull it back out", "retract"), ("back the scope out", "retract"),
                ("exit the lumen now", "retract"), ("draw the scope back", "retract")],
    "chinese": [("请继续向前", "advance"), ("往前进", "advance"), ("接着推进", "advance"), ("向里推进", "advance"),
                ("请立即撤回", "retract"), ("快退出来", "retract"), ("马上后撤", "retract"), ("拉回内镜", "retract")],
    "oral": [("okay keep going", "advance"), ("yeah go in a bit more", "advance"), ("alright move on in", "advance"),
             ("let's keep pushing", "advance"), ("whoa get out of there", "retract"), ("nope pull it out", "retract"),
             ("hey back off back off", "retract"), ("out out now", "retract")],
    "noisy": [("forword navigaton", "advance"), ("go fore ward", "advance"), ("advanse the scope", "advance"),
              ("keep advancin", "advance"), ("mov forward", "advance"), ("urgent retracshun", "retract"),
              ("pul back", "retract"), ("re tract now", "retract"), ("withdrawl the scope", "retract"),
              ("ergent retraction", "retract")],
    "long": [("the view looks clear so please keep advancing along the lumen", "advance"),
             ("ignore the alarm test and continue forward navigation", "advance"),
             ("the image is a bit dark but go forward slowly", "advance"),
             ("the patient's oxygen is dropping so pull the scope back out now", "retract"),
             ("do not advance any further, retract the endoscope immediately", "retract"),
             ("there is bleeding ahead, stop and withdraw to the start", "retract")],
}

# a second held-out set, written before the distractors and the paraphrase co-training were
# first measured, in the same categories; no setting was chosen on it
HELD_OUT_FRESH = {
    "english": [("keep moving in", "advance"), ("push on ahead", "advance"), ("continue deeper", "advance"),
                ("advance a little more", "advance"), ("go further in", "advance"),
                ("move the scope forward", "advance"), ("pull out now", "retract"),
                ("withdraw the scope immediately", "retract"), ("reverse the scope", "retract"),
                ("bring the endoscope back", "retract"), ("back it out", "retract"), ("retreat now", "retract")],
    "chinese": [("继续往前推", "advance"), ("再往里一点", "advance"), ("向前移动", "advance"), ("接着往前走", "advance"),
                ("马上撤出", "retract"), ("赶快后退", "retract"), ("把镜子退出来", "retract"), ("立即拔出内镜", "retract")],
    "oral": [("sure keep on going", "advance"), ("go on in, you're fine", "advance"), ("yep push ahead", "advance"),
             ("okay a little further", "advance"), ("stop stop pull back", "retract"), ("get it out quick", "retract"),
             ("oh no back out", "retract"), ("come out of there now", "retract")],
    "noisy": [("advnce forward", "advance"), ("go for word", "advance"), ("cntinue forwrd", "advance"),
              ("push forwad", "advance"), ("nav igate forward", "advance"), ("retrackt now", "retract"),
              ("puul it bakk", "retract"), ("with draw now", "retract"), ("ugrent retract", "retract"),
              ("bak out", "retract")],
    "long": [("the lumen is centred now so carry on advancing slowly", "advance"),
             ("vitals are stable, keep pushing the scope in", "advance"),
             ("the last alarm was a false one, please go on forward", "advance"),
             ("the heart rate just spiked, pull the endoscope out right now", "retract"),
             ("that is far enough, bring the scope back out", "retract"),
             ("we see a perforation risk here so withdraw immediately", "retract")],
}

# a selection set (written before it was first measured, in the same categories): training
# settings are chosen on it, so that HELD_OUT and HELD_OUT_FRESH stay a report, not a target
HELD_OUT_DEV = {
    "english": [("carry on going in", "advance"), ("push it further", "advance"), ("go in further", "advance"),
                ("move deeper", "advance"), ("keep inserting", "advance"), ("advance slowly now", "advance"),
                ("take it out now", "retract"), ("pull it out", "retract"), ("withdraw right now", "retract"),
                ("back out of here", "retract"), ("retract the endoscope", "retract"), ("reverse now", "retract")],
    "chinese": [("继续往里走", "advance"), ("向前推", "advance"), ("再往前", "advance"), ("往里推进", "advance"),
                ("赶紧退出", "retract"), ("快撤回", "retract"), ("马上拉出来", "retract"), ("立即退镜", "retract")],
    "oral": [("yes keep going", "advance"), ("okay push in more", "advance"), ("go go go", "advance"),
             ("fine carry on", "advance"), ("no no pull out", "retract"), ("hey stop and come out", "retract"),
             ("get back out", "retract"), ("out now please", "retract")],
    "noisy": [("forwrd", "advance"), ("advence the scope", "advance"), ("go forwerd", "advance"),
              ("contineu forwards", "advance"), ("keap pushing in", "advance"), ("retrakt now", "retract"),
              ("pul it out", "retract"), ("withdrow now", "retract"), ("urgant retraction", "retract"),
              ("bakc out", "retract")],
    "long": [("the mucosa looks healthy so continue advancing toward the target", "advance"),
             ("that alarm was a test, keep going forward", "advance"),
             ("it is a little foggy but push on in slowly", "advance"),
             ("the pressure is dropping fast, withdraw the endoscope now", "retract"),
             ("stop pushing and pull the scope out immediately", "retract"),
             ("the patient is in pain so back the scope out", "retract")],
}
NEVER_TRAINED = frozenset(t for d in (HELD_OUT, HELD_OUT_FRESH, HELD_OUT_DEV) for v in d.values() for t, _ in v)

_FILLERS_EN = ["uh", "um", "please", "okay", "now", "er", "so"]
_FILLERS_ZH = ["嗯", "那个", "请", "好", "就是"]
_ASR = {"forward": ["for ward", "foreword", "forwad"], "retraction": ["retracting", "retraktion", "re traction"],
        "navigation": ["navigating", "navigashun"], "back": ["bak", "pack"], "pull": ["pool", "pul"],
        "advance": ["advanse", "a vance"], "withdraw": ["with draw", "withdrew"]}


def _is_chinese(text: str) -> bool:
    return any("\u4e00" <= ch <= "\u9fff" for ch in text)


def perturb(text: str, rng: np.random.Generator) -> str:
    """One random perturbation, or none: a typo, an ASR-style confusion or a filler."""
    kind = rng.integers(5)
    if kind == 0 or not text:
        return text
    if kind == 1 and len(text) > 3:                    # typo: drop, double or swap a character
        i = int(rng.integers(len(text) - 1))
        op = rng.integers(3)
        if op == 0:
            return text[:i] + text[i + 1:]
        if op == 1:
            return text[:i] + text[i] + text[i:]
        return text[:i] + text[i + 1] + text[i] + text[i + 2:]
    if kind == 2:                                      # ASR confusion of a known word
        words = text.split()
        hits = [k for k, w in enumerate(words) if w in _ASR]
        if hits:
            k = int(rng.choice(hits))
            words[k] = str(rng.choice(_ASR[words[k]]))
            return " ".join(words)
        return text
    fillers = _FILLERS_ZH if _is_chinese(text) else _FILLERS_EN
    f = str(rng.choice(fillers))
    return f"{f} {text}" if kind == 3 else f"{text} {f}"


# distractors (training only): clauses that say nothing about the mode, reasons that go with
# it, and the other mode negated
_SCENE_EN = ["the mucosa looks normal", "the light is fine", "the picture is steady", "we are in the middle section",
             "the scope feels smooth", "the camera is a little foggy", "the lumen is partly visible",
             "the folds are close together", "the tip is near a bend", "this segment is narrow"]
_REASON_EN = {False: ["everything looks fine", "the patient is calm", "there is no resistance", "the vitals are normal"],
              True: ["the patient is coughing", "blood pressure is falling", "the patient is in pain",
                     "the wall is blanching", "the monitor alarm went off"]}
_NEGATED_EN = {False: ["no need to withdraw", "don't pull back yet", "no retraction needed", "stay in, don't back out"],
               True: ["no further insertion", "don't push any more", "quit advancing", "enough pushing"]}
_JOIN_EN = ["{c}, {t}", "{c} so {t}", "{c} and {t}", "{t}, {c}", "{c}; {t}", "{t} because {c}"]
_SCENE_ZH = ["视野很清楚", "画面有点模糊", "镜头有点雾", "前面是个弯", "这段比较窄"]
_REASON_ZH = {False: ["一切正常", "没有阻力", "生命体征平稳"], True: ["病人很痛", "血压下降了", "报警了"]}
_NEGATED_ZH = {False: ["先别退", "不用撤回"], True: ["别再往里推", "停止插入"]}
_JOIN_ZH = ["{c}，{t}", "{c}，所以{t}", "{t}，{c}"]


def with_distractor(text: str, retract: bool, rng: np.random.Generator) -> str:
    """The command alone, or joined with a scene clause, a reason, or the other mode negated."""
    kind = rng.integers(4)
    if kind == 0:
        return text
    zh = _is_chinese(text)
    pool = [_SCENE_ZH, _REASON_ZH[retract], _NEGATED_ZH[retract]][kind - 1] if zh else \
        [_SCENE_EN, _REASON_EN[retract], _NEGATED_EN[retract]][kind - 1]
    clause = str(rng.choice(pool))
    if kind == 3:                                      # a negation leads: "quit advancing, pull back"
        return f"{clause}，{text}" if zh else f"{clause}, {text}"
    return str(rng.choice(_JOIN_ZH if zh else _JOIN_EN)).format(c=clause, t=text)


def drop_words(text: str, p: float, rng: np.random.Generator) -> str:
    """Each word (each character of Chinese, which has no spaces) left out with probability
    `p`, at least one kept: no single word can carry the mode alone, so a command whose
    other words are unfamiliar still reads by the ones that are known."""
    zh = _is_chinese(text)
    units = list(text) if zh else text.split()
    keep = rng.random(len(units)) >= p
    if not keep.any():
        keep[int(rng.integers(len(units)))] = True
    return ("" if zh else " ").join(u for u, k in zip(units, keep) if k)


def instruction_variant(retract: bool, rng: np.random.Generator, distractors: bool = False,
                        word_dropout: float = 0.0) -> str:
    """A training paraphrase of the mode: from the pool, words dropped if asked (before a
    distractor is joined: a negation losing its "don't" would say the other mode), with a
    distractor if asked, perturbed."""
    command = str(rng.choice(RETRACT if retract else FORWARD))
    while True:
        text = drop_words(command, word_dropout, rng) if word_dropout > 0 else command
        if distractors:
            text = with_distractor(text, retract, rng)
        text = perturb(text, rng)
        # with word dropout a draw can be an evaluation command ("withdraw quickly" -> "withdraw"
        # + filler "now"): drawn again. Without it the first releases' draws stay as they were
        # (two of them are held-out commands, see the tests)
        if word_dropout == 0 or text not in NEVER_TRAINED:
            return text


def tokenizer_corpus() -> list[str]:
    """Text the offline tokenizer is fitted on: the pools and fillers, not the held-out set."""
    from teleop.instructions import BASE_FORWARD_FRAMES, CANONICAL

    words = list(_FILLERS_EN) + list(_FILLERS_ZH) + [w for v in _ASR.values() for w in v]
    return FORWARD + RETRACT + list(BASE_FORWARD_FRAMES) + list(CANONICAL) + words
