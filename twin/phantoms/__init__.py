"""Lumen phantoms: colon and its dilated variant colon-wide (seen domain), lung and stomach
(unseen), or a user's mesh."""

from twin.phantoms.model import Branch, Phantom, Region
from twin.phantoms.custom import LumenFiles, load_custom
from twin.phantoms.registry import NAMES, build_phantom

__all__ = ["Branch", "Phantom", "Region", "NAMES", "build_phantom", "load_custom", "LumenFiles"]
