"""The offline commands, one module each: replay, check, evaluate, calibrate, tune, smooth,
benchmark (+ ablation, plot), demo.
"""
