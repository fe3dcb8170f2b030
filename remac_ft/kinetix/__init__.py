"""Kinetix (2-D physics, RTC's main benchmark) for remac-ft: levels, the batched task
adapter, a PPO expert trainer, mixture-of-experts demonstrations and the CLI.

Optional: ``pip install -e ".[kinetix]"``. Nothing outside this package imports JAX or
kinetix-env at module import time, so the ALOHA pipeline works without the extra.
"""
