"""Test-session setup shared by every layer."""

from app.learning.blas import single_threaded_blas

single_threaded_blas()
