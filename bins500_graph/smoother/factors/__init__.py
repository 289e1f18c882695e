"""Factors of the batch smoother, one module per factor type (gtsam CustomFactors and built-ins).

Keys, tangent orders and the residual definitions are derived in ``docs/smoother.md``.  Every
CustomFactor fills every requested Jacobian with its exact shape (a wrong or missing Jacobian
crashes the interpreter, DESIGN.md pitfall 2).
"""
