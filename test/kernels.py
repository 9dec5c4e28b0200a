"""The compiled kernels' instruction-set builds, for the tests that compare them."""


ISAS = ('baseline', 'avx2', 'avx512')


def under_each_isa(kernel, run, isas=ISAS) -> list:
    """
    Return ``run()`` on each instruction-set build, the baseline first.

    Where a build is missing (or the CPU lacks it), that run is the baseline again. The
    kernel's choice is restored afterwards.
    """
    before = kernel.set_isa(None)
    outs = []
    try:
        for isa in isas:
            try:
                kernel.set_isa(isa)
            except ValueError:
                kernel.set_isa('baseline')
            outs.append(run())
    finally:
        kernel.set_isa(before)
    return outs
