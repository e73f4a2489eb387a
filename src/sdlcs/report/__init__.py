"""Report: tables and figures (:mod:`~sdlcs.report.figures`, :mod:`~sdlcs.report.plotting`) and the
reproduction of the paper's Tables I-III and Figs. 3-8 (:mod:`~sdlcs.report.reproduce`)."""
