"""The designed filters, and on request the whole discrete controller ``C_i F_i``, for a motion controller.

- :mod:`~casapeak.export.sections`: Tustin prewarped at each filter's ``f0``, as second-order
  sections (scipy's layout), ``control.TransferFunction(num, den, dt)`` and ``scipy`` SOS arrays;
- :mod:`~casapeak.export.realisation`: the sections in transposed direct form II or by the delta
  operator, in double, float or Q31, with the C code's arithmetic emulated;
- :mod:`~casapeak.export.accuracy`: each realisation against the designed continuous filter, the
  choice of one that holds it, the refusal of a precision that cannot (with its numbers);
- :mod:`~casapeak.export.writers`, :mod:`~casapeak.export.ccode`, :mod:`~casapeak.export.fmu`: JSON,
  CSV, SOS text, ``.mat``, C99, an FMI 2.0 Co-Simulation FMU;
- :mod:`~casapeak.export.verify`: (20)-(22) with the exported response, the plant scanned with it;
- :mod:`~casapeak.export.run`: :func:`export_results`, what ``casapeak export`` runs.
"""

from casapeak.export.accuracy import PrecisionError, choose_realisation, measure, reference_signal
from casapeak.export.realisation import PRECISIONS, STRUCTURES, Realisation, realise
from casapeak.export.run import FORMATS, AxisExport, ExportResult, export_results, load_results
from casapeak.export.sections import SecondOrderSections, filter_sections, loop_sections, peak_filter_sections

__all__ = ["FORMATS", "PRECISIONS", "STRUCTURES", "AxisExport", "ExportResult", "PrecisionError", "Realisation",
           "SecondOrderSections", "choose_realisation", "export_results", "filter_sections", "load_results",
           "loop_sections", "measure", "peak_filter_sections", "realise", "reference_signal"]
