"""What a user types after `--policy`, turned into a policy of the one interface
(`endolift.policy.interface`):

  FOLDER            a policy folder: EndoLIFT's (config.json + model.pt) or a baseline's
                    (baseline.json, `endolift.baselines`)
  module:Class      `Class()` from an importable module (the working directory is on the
  module:Class=ARG  path, as uvicorn has it), or `Class.load(ARG)`

The spec travels to worker processes as text, so every worker builds the same policy."""

from __future__ import annotations

import importlib
import os
import sys
from pathlib import Path

from endolift.errors import PolicyError
from endolift.policy.interface import check_policy


def load_policy(spec: str | Path):
    """A policy from a folder or a `module:Class[=ARG]` spec; `policy.spec` is set to it."""
    spec = str(spec)
    folder = Path(spec)
    if folder.is_dir():
        if (folder / "baseline.json").is_file():
            from endolift.baselines.checkpoint import load_baseline

            policy = load_baseline(folder)
        else:
            from endolift.policy.policy import Policy

            policy = Policy.load(folder)
    elif ":" in spec and not folder.exists():
        module, _, rest = spec.partition(":")
        name, _, arg = rest.partition("=")
        if "" not in sys.path and os.getcwd() not in sys.path:     # a user's module beside them, as uvicorn does
            sys.path.insert(0, os.getcwd())
        try:
            cls = getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError) as e:
            raise PolicyError(f"--policy {spec}: cannot import {name!r} from {module!r} ({e})") from None
        try:
            policy = cls.load(arg) if arg else cls()
        except PolicyError:
            raise
        except Exception as e:  # noqa: BLE001  (a user's constructor may raise anything)
            raise PolicyError(f"--policy {spec}: building it raised {type(e).__name__}: {e}") from None
    elif ":" not in spec:
        raise PolicyError(f"policy folder {spec} does not exist")
    else:
        raise PolicyError(f"--policy {spec}: neither a policy folder nor module:Class")
    check_policy(policy, f"--policy {spec}")
    policy.spec = spec
    return policy


def policy_label(spec: str) -> str:
    """A readable name: a folder's name (its run's name for runs/X/policy), or the class name."""
    p = Path(spec)
    if p.exists():
        p = p.resolve()
        return p.parent.name if p.name == "policy" else p.name
    return spec.partition(":")[2].partition("=")[0] or spec
