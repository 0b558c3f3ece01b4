"""A study's shared pieces: :mod:`casapeak.study.context` (the FMU worker call, the scan call, the
design's spectra), below the modules that run the stages."""
