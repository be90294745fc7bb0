"""The worst case over the uncertainty set, searched: projected gradient ascent in the box of the
Monte-Carlo ranges from the worst draws of a first batch, against the Monte-Carlo maximum of
the same compute budget.

- :mod:`.measures`: the measures maximised and their smooth stand-ins;
- :mod:`.probe`: plants of the box in batches, directional derivatives (forward differences or
  one jvp) for many starts at once;
- :mod:`.search`: the ascent, its budget, picking the worst;
- :mod:`.case`: one loop's worst case (``python -m fjtune worst``, tune's adversary), how it is
  searched (:class:`.case.Search`);
- :mod:`.from_config`: the config edge (``worst.*`` into a Search, the replay overrides).

The box itself, plants at its coordinates and the model's validity over it are the simulation
layer's (:mod:`fjtune.sim.uncertainty`), beside the Monte-Carlo draws it mirrors.
"""

from .case import Search, WorstCase, worst_case
from .measures import MEASURES
from .search import Ascent, ascend

__all__ = ["Search", "WorstCase", "worst_case", "MEASURES", "Ascent", "ascend"]
