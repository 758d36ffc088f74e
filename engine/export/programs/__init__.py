"""Robot programs of a solved job: the certified path as a program its controller runs.

:mod:`engine.export.programs.motion` turns a job and its result into a :class:`MotionPlan`
(tool frame, work object = the placement, the targets with the certified configuration,
speeds, a timed joint trajectory); one module per language writes it:

========  =====================  ==========================================
format    arms                   module
========  =====================  ==========================================
urscript  Universal Robots       :mod:`engine.export.programs.urscript`
krl       KUKA                   :mod:`engine.export.programs.krl`
rapid     ABB                    :mod:`engine.export.programs.rapid`
fanuc     FANUC                  :mod:`engine.export.programs.fanuc`
val3      Staubli                :mod:`engine.export.programs.val3`
csv/json  every arm (URDF too)   :mod:`engine.export.programs.trajectory`
========  =====================  ==========================================

:func:`formats_for` says which apply to a job's result; :func:`write_program` writes one,
:func:`write_programs` several from one motion plan.
"""

from __future__ import annotations

from engine.export.programs.motion import (
    MotionPlan,
    PositionerPlan,
    ProgramFile,
    ProgramOptions,
    ProgramUnavailable,
    Target,
    motion_plan,
)
from engine.export.programs.registry import (
    FORMATS,
    ProgramFormat,
    check_request,
    formats_for,
    formats_for_vendor,
    write_program,
    write_programs,
)

__all__ = [
    "FORMATS",
    "MotionPlan",
    "PositionerPlan",
    "ProgramFile",
    "ProgramFormat",
    "ProgramOptions",
    "ProgramUnavailable",
    "Target",
    "check_request",
    "formats_for",
    "formats_for_vendor",
    "motion_plan",
    "write_program",
    "write_programs",
]
