from .plant import Plant, PlantParams, solve
from .reference import Reference, RefSample, feedforward, reference_sample, time_derivatives
from .robots import ROBOTS, SINGLE_LINK, TWO_LINK, Robot

__all__ = [
    "Plant", "PlantParams", "solve", "Reference", "RefSample", "feedforward",
    "reference_sample", "time_derivatives", "ROBOTS", "SINGLE_LINK", "TWO_LINK", "Robot",
]
