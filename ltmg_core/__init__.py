"""ltmg_core: landmark transfer with minimal graph, as pure functions on (V, F) arrays.

The pipeline (paper sections in brackets): :mod:`~ltmg_core.mesh` loading and validation,
:mod:`~ltmg_core.geodesics` [4.1], :mod:`~ltmg_core.descriptor` and :mod:`~ltmg_core.features`
[4.2], full graph in :mod:`~ltmg_core.prepare` [4.3], :mod:`~ltmg_core.minimal_graph` [5],
:mod:`~ltmg_core.matching` [6.2, App. A], :mod:`~ltmg_core.idw` and :mod:`~ltmg_core.localize`
[6.3], orchestrated by :mod:`~ltmg_core.transfer` [7.1]. Nothing here imports Qt or VTK.
"""

__version__ = "0.1.0"

from .errors import Cancelled, LandmarkFileError, LtmgError, MeshError, TransferError
from .landmarks_io import NamedPoint, read_landmarks, write_landmarks
from .mesh import clean_mesh, read_mesh
from .params import Params
from .prepare import PreparedMesh, Progress, iter_prepare, prepare_mesh
from .surface import SurfacePoint
from .transfer import Landmark, LandmarkResult, TargetResult, TargetSession, iter_transfer, transfer

__all__ = [
    "Cancelled",
    "Landmark",
    "LandmarkFileError",
    "LandmarkResult",
    "LtmgError",
    "MeshError",
    "NamedPoint",
    "Params",
    "PreparedMesh",
    "Progress",
    "SurfacePoint",
    "TargetResult",
    "TargetSession",
    "TransferError",
    "__version__",
    "clean_mesh",
    "iter_prepare",
    "iter_transfer",
    "prepare_mesh",
    "read_landmarks",
    "read_mesh",
    "transfer",
    "write_landmarks",
]
