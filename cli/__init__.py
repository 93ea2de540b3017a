from core.blas import pin_openblas_kernels

pin_openblas_kernels()  # before anything loads numpy
