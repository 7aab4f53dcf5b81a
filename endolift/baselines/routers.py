"""The paper's two language-to-bit front ends ("Baselines and Ablations"): a router fitted
on the five policy-visible instruction anchors turns any instruction into the axial bit,
and the bit's single canonical string goes to a frozen EndoLIFT.

- `KeywordRouter`: the words that occur only in the retraction anchor ("urgent",
  "retraction"); an instruction with any of them is a retraction, every other one
  forward navigation.
- `TfidfRouter`: scikit-learn's `TfidfVectorizer` on character n-grams (1-4, within word
  boundaries) of the five anchors; an instruction takes the bit of its most
  cosine-similar anchor.

    endolift-twin eval offline --policy endolift.baselines.routers:TfidfRouter --data DIR
    endolift-twin eval offline --policy endolift.baselines.routers:TfidfRouter=FOLDER ...   # another frozen policy

`route(texts)` gives the bits, so the router's own intent accuracy is measured apart
from the policy's (`eval offline` reports it)."""

from __future__ import annotations

import re
from abc import ABC, abstractmethod

import numpy as np

from endolift.policy.interface import PolicyInputs
from teleop.instructions import BASE_FORWARD_FRAMES, FORWARD_NAVIGATION, URGENT_RETRACTION, mode_of
from twin.mode import Mode

ANCHORS = (*BASE_FORWARD_FRAMES, FORWARD_NAVIGATION, URGENT_RETRACTION)     # the five the policy sees in training
_WORD = re.compile(r"\w+")


def _words(text: str) -> set[str]:
    return set(_WORD.findall(text.lower()))


class RouterPolicy(ABC):
    """A router in front of a frozen policy: each instruction becomes its bit's canonical
    string. `policy`: an EndoLIFT folder (default the shipped one) or a policy object."""

    name = "router"

    def __init__(self, policy=None):
        from endolift.policy.policy import SHIPPED, Policy

        self.policy = Policy.load(policy or SHIPPED) if policy is None or isinstance(policy, str) else policy
        inner = self.policy.inputs
        self.inputs = PolicyInputs(proprio=inner.proprio, route=inner.route, instruction="text",
                                   image_size=inner.image_size, horizon=inner.horizon,
                                   action_scale=inner.action_scale)
        retract = np.array([mode_of(a) == Mode.RETRACT for a in ANCHORS])
        self.fit(list(ANCHORS), retract)

    @classmethod
    def load(cls, arg: str):
        return cls(arg)

    @abstractmethod
    def fit(self, anchors: list[str], retract: np.ndarray) -> None:
        """Learn the router from the anchors and their bits."""

    @abstractmethod
    def route(self, texts) -> np.ndarray:
        """[N] bool: True where the router reads a retraction."""

    def canonical(self, texts) -> list[str]:
        """The canonical string each instruction is routed to (what the policy is given)."""
        return [URGENT_RETRACTION if r else FORWARD_NAVIGATION for r in self.route(texts)]

    def predict(self, rgb, instruction, prev_action, seed=0, proprio=None, route=None):
        canonical = self.canonical([instruction] if isinstance(instruction, str) else list(instruction))
        return self.policy.predict(rgb, canonical[0] if isinstance(instruction, str) else canonical, prev_action,
                                   seed=seed, proprio=proprio, route=route)


class KeywordRouter(RouterPolicy):
    name = "keyword router"

    def fit(self, anchors, retract):
        fwd = set().union(*(_words(a) for a, r in zip(anchors, retract) if not r))
        self.keywords = sorted(set().union(*(_words(a) for a, r in zip(anchors, retract) if r)) - fwd)

    def route(self, texts):
        return np.array([bool(_words(t) & set(self.keywords)) for t in texts])


class TfidfRouter(RouterPolicy):
    name = "char TF-IDF router"

    def fit(self, anchors, retract):
        from sklearn.feature_extraction.text import TfidfVectorizer

        self.vectorizer = TfidfVectorizer(analyzer="char_wb", ngram_range=(1, 4), lowercase=True)
        self.anchor_vectors = self.vectorizer.fit_transform(anchors)
        self.anchor_retract = np.asarray(retract, dtype=bool)

    def route(self, texts):
        sims = (self.vectorizer.transform(list(texts)) @ self.anchor_vectors.T).toarray()   # rows L2-normalized
        return self.anchor_retract[sims.argmax(axis=1)]
