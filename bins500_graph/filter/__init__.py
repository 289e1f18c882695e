"""The forward filter: alignment, robust error-state Kalman filter, autonomous navigation.

Modules in pipeline order: :mod:`~bins500_graph.filter.state` (named state layouts),
:mod:`~bins500_graph.filter.error_model` (phi-angle F, Q), :mod:`~bins500_graph.filter.kernels`
(compiled propagation), :mod:`~bins500_graph.filter.alignment` (coarse, fine, in-motion),
:mod:`~bins500_graph.filter.ekf` (robust update), :mod:`~bins500_graph.filter.forward` (the run),
:mod:`~bins500_graph.filter.result` (:class:`ForwardResult`).

The library entry point is :func:`run_forward`.

References
----------
Groves, P. D. (2013). Principles of GNSS, Inertial, and Multisensor Integrated Navigation Systems,
2nd ed., ch. 14.
"""

from bins500_graph.filter.result import ForwardResult


def run_forward(*args, **kwargs):
    """See :func:`bins500_graph.filter.forward.run_forward` (imported lazily: numba kernels)."""
    from bins500_graph.filter.forward import run_forward as _run_forward

    return _run_forward(*args, **kwargs)


__all__ = ["ForwardResult", "run_forward"]
