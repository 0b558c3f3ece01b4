"""The design study: :mod:`casapeak.study.study` (the :class:`~casapeak.study.study.Study` context
and the stage names), one module per stage (:mod:`~casapeak.study.plant`,
:mod:`~casapeak.study.controllers`, :mod:`~casapeak.study.scan`, :mod:`~casapeak.study.identification`,
:mod:`~casapeak.study.spectrum`, :mod:`~casapeak.study.design`, :mod:`~casapeak.study.evaluation`,
:mod:`~casapeak.study.verification`, :mod:`~casapeak.study.verdict`, :mod:`~casapeak.study.robust`),
each a function ``(study) -> (summary, arrays)``, the typed summaries
(:mod:`~casapeak.study.summaries`), what the stages share (:mod:`~casapeak.study.context`: the FMU
worker call, the scan call, the design's spectra) and one runner (:mod:`~casapeak.study.runner`).

Imports go one way: runner -> stages -> study, context; this package's ``__init__`` imports none of
them.
"""
