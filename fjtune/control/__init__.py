from .base import Controller, Nominal
from .difference import DifferenceController
from .observer import ObserverController

CONTROLLERS = {"observer": ObserverController(), "difference": DifferenceController()}

__all__ = ["Controller", "Nominal", "ObserverController", "DifferenceController", "CONTROLLERS"]
