"""The muscle-knee model: parameters, geometry, muscle, full and reduced models."""

from . import consistency  # noqa: F401  (registers the subject's physics checks with params)
