"""Objectives: small functions returning named terms; loops sum the losses with config weights."""
from .dynamics import dynamics_terms, valid_transitions

__all__ = ["dynamics_terms", "valid_transitions"]
