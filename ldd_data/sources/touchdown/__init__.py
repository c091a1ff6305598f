"""Touchdown sources: the street graph (distances for the reward) and the route ingester."""
from ..report import REPORT
from .graph import GraphError, TouchdownGraph, haversine_m
from .ingest import ingest_touchdown, split_from_name, touchdown_fields
from .views import (
           CLASS_NAMES,
           WINDOW,
           SegmentationError,
           SegmentationMaps,
           caption,
           facing_column,
           view_window,
)

__all__ = [
           "CLASS_NAMES",
           "REPORT",
           "WINDOW",
           "GraphError",
           "SegmentationError",
           "SegmentationMaps",
           "TouchdownGraph",
           "caption",
           "facing_column",
           "haversine_m",
           "ingest_touchdown",
           "split_from_name",
           "touchdown_fields",
           "view_window",
]
