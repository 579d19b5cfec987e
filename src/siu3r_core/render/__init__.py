"""Differentiable Gaussian rasterizer: ``rasterize`` (functional spec), ``render`` (Gaussians + Cameras)."""

from .rasterize import BACKENDS, RenderOutput, rasterize, render

__all__ = ["BACKENDS", "RenderOutput", "rasterize", "render"]
