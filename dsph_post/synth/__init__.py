"""Synthetic scenes with known answers, written in DualSPHysics formats."""
