"""What one FMU variable is: the metadata the model description needs beyond pythonfmu's."""

from __future__ import annotations  # `float | None` below, on Python 3.9 too

from dataclasses import dataclass


@dataclass(frozen=True)
class FmuVariable:
    """One scalar Real variable of a suspension FMU.

    `name` is the structured FMI name (``E.force.x``). `unit` is one of the unit strings of
    ``model_description.UNITS`` (``"1"`` for dimensionless). `depends_on` lists the names of the
    knowns an output depends on directly (Outputs section of ModelStructure); `None` means all.
    `initial_depends_on` is the same for the InitialUnknowns section.
    """

    name: str
    causality: str  # "parameter" | "calculatedParameter" | "input" | "output" | "local"
    variability: str  # "fixed" | "tunable" | "discrete" | "continuous"
    unit: str
    description: str
    start: float | None = None
    initial: str | None = None  # "exact" | "approx" | "calculated" | None (FMI default)
    min: float | None = None
    max: float | None = None
    display_unit: str | None = None
    depends_on: tuple[str, ...] | None = None
    initial_depends_on: tuple[str, ...] | None = None
