from core.blas import pin_openblas_kernels

pin_openblas_kernels()  # imported before any test module or conftest loads numpy: one answer on every CPU
