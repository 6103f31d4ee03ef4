"""Evaluation: metrics, baselines (classical and Blender's own), the report and its figures."""
