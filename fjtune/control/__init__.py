from ..errors import FjtuneError
from .base import Controller, Nominal
from .difference import DifferenceController
from .observer import ObserverController

# The one table from a controller's name (the config's controller.kind) to the controller.
CONTROLLERS: dict[str, Controller] = {c.name: c for c in (ObserverController(), DifferenceController())}


def controller_named(name: str) -> Controller:
    """The controller called ``name`` (a key of :data:`CONTROLLERS`)."""
    if name not in CONTROLLERS:
        raise FjtuneError("controller", name, f"must be one of {', '.join(CONTROLLERS)}")
    return CONTROLLERS[name]


__all__ = ["Controller", "Nominal", "ObserverController", "DifferenceController", "CONTROLLERS", "controller_named"]
