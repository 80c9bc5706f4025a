"""The thesis's experiments reproduced on the simulated Anklebot: numbers, plots, report.

``talus reproduce -o DIR`` runs chapter 4's tests 1-2 (mock-up) and chapter 5's tests 1-4
(the case-study ankle) with the thesis's estimator settings, over several seeds, sets the
results beside the thesis's (Table 3, the momentum observer's and the combined filter's
lags, eq. 5.1's ``e``), adds what limits the accuracy and the friction bias of an
identification run, and writes ``README.md``, ``results.json`` and PNG figures in the
manner of figures 10, 18, 24 and 26-29 into ``DIR``.

Modules: :mod:`~estimation.reproduce.experiments` (the numerics),
:mod:`~estimation.reproduce.figures` (matplotlib), :mod:`~estimation.reproduce.report`
(the Markdown, one function per section, and :func:`reproduce`, the run),
:mod:`~estimation.reproduce.thesis` (the thesis's numbers). Importing this package
loads none of them::

    from estimation.reproduce.report import reproduce
    reproduce("docs/reproduction", seeds=[0, 1, 2, 3, 4])
"""
