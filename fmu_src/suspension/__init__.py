"""Rigid-body suspension corner dynamics (Newton-Euler, after Blundell & Harty). No FMI here."""

from . import constraints, corner, forces, frames, mechanism, model, quantities, tables  # noqa: F401
from .corner import Corner, InputError, TravelError  # noqa: F401
from .model import load_model  # noqa: F401
from .quantities import ModelError  # noqa: F401
