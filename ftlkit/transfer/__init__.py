"""Fractional transfer (floor 1, docs/architecture.md): the plan as data and its application with the audit.

plans       transfer plans as data, by tensor name (light: no torch)
fractional  a plan applied to a freshly initialised agent, W_T = W_T + omega W_S, and the audit of every tensor
"""
