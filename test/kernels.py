"""The compiled kernels' instruction-set builds, for the tests that compare them."""


def under_each_isa(kernel, run) -> list:
    """
    Return ``[run() on the baseline build, run() on the AVX2 build]``.

    Where there is no AVX2 build (or no AVX2), the second run is the baseline again. The
    kernel's choice is restored afterwards.
    """
    before = kernel.set_isa(None)
    outs = []
    try:
        for isa in ('baseline', 'avx2'):
            try:
                kernel.set_isa(isa)
            except ValueError:
                kernel.set_isa('baseline')
            outs.append(run())
    finally:
        kernel.set_isa(before)
    return outs
