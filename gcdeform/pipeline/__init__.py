"""The pipeline API: files in, files out, a result object back. The CLI only wraps these.

Each function takes the options of the command of the same name and returns a
result whose ``as_dict()`` is the command's JSON document. Nothing is printed:
warnings and progress go to an :class:`Events` object (the default says
nothing); warnings are also listed in the result. Every bad input raises a
:class:`~gcdeform.errors.GcdeformError`; outputs are written atomically.

One module per job (:mod:`.bind` holds bind and deform, which prepare their
inputs alike; :mod:`.cages` check, cage and repair; :mod:`.fit` fits poses to targets); the private modules hold
what jobs share: the run and its events, inputs, output checks, posed-mesh writers.
Data flows one way: inputs, then the coordinates, then the writers.

>>> import gcdeform, tempfile, os
>>> from gcdeform.data import example
>>> d = tempfile.mkdtemp()
>>> b = gcdeform.bind_file(example("arm.obj"), example("arm_cage.obj"), os.path.join(d, "arm.npz"))
>>> b.points, b.cage_faces
(2089, 112)
>>> a = gcdeform.apply_files(b.output, [example("arm_cage_pose1.obj")], os.path.join(d, "posed.ply"))
>>> [os.path.basename(p) for p in a.outputs]
['posed.ply']
>>> r = gcdeform.report_files(b.output, [example("arm_cage_pose1.obj")], max_distortion=1.2)
>>> [(f.gate, f.threshold) for f in r.gate_failures]
[('max_distortion', 1.2)]
"""

from ._outputs import output_names
from ._run import Events
from .apply import ApplyResult, apply_files
from .bind import BindResult, DeformResult, bind_file, deform_files
from .cages import CageResult, CheckResult, RepairResult, cage_file, check_files, repair_file
from .compare import CompareResult, compare_files
from .fit import FitFrame, FitResult, fit_files
from .info import InfoResult, info_file
from .report import GateFailure, ReportResult, report_files

__all__ = ["Events", "cage_file", "repair_file", "bind_file", "apply_files", "deform_files", "report_files",
           "check_files", "info_file", "compare_files", "fit_files", "CageResult", "RepairResult", "DeformResult",
           "BindResult", "ApplyResult", "ReportResult", "GateFailure", "CheckResult", "InfoResult", "CompareResult",
           "FitResult", "FitFrame", "output_names"]
