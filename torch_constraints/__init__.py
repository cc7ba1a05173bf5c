"""torch_constraints: learning task constraints in the operational space formulation.

Implements Lin, Ray & Howard, "Learning Task Constraints in Operational Space Formulation"
(ICRA 2017): from observations ``u = A(x)^+ b(x) + N(x) pi(x)`` learn the null-space component
(eq. 6), the constraint matrix ``A(x)`` row by row (Alg. 1/2) and its rank (eq. 10).
"""

from . import features, io, metrics, objectives
from .api import learn_constraints
from .basis import RBFBasis
from .ensemble import ConstraintEnsemble, learn_ensemble, load_ensemble
from .evaluation import evaluate
from .features import JacobianRows
from .fileformat import FORMAT_VERSION, load
from .io import read_recording
from .metrics import ncpe, nnce, npoe, nppe, nupe
from .model import LearnedConstraints
from .spherical import angles_to_unit, unit_to_angles
from .trainer import AmbiguousRankWarning, Trainer, TrainInfo

__all__ = [
    "ConstraintEnsemble",
    "FORMAT_VERSION",
    "JacobianRows",
    "LearnedConstraints",
    "RBFBasis",
    "AmbiguousRankWarning",
    "Trainer",
    "TrainInfo",
    "angles_to_unit",
    "evaluate",
    "features",
    "io",
    "read_recording",
    "learn_constraints",
    "learn_ensemble",
    "load",
    "load_ensemble",
    "metrics",
    "ncpe",
    "nnce",
    "npoe",
    "nppe",
    "nupe",
    "objectives",
    "unit_to_angles",
]

__version__ = "0.1.0"
