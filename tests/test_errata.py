"""Errata of (4.71) and (4.73) in docs/reference.md: the scaling of the singularity and orthogonality indices."""

import numpy as np
import pytest

from controllers.vscmg import orthogonality_index, singularity_index

RNG = np.random.default_rng(24)


def test_singularity_index_scales_as_h_to_the_sixth_4_71():
    """det([D1][D1]^T) of a (3, N) [D1] whose columns are angular momenta scales as h^6: (4.71)'s 1/h_bar^2
    leaves delta with the dimension of h^4; 1/h_bar^6 would make it non-dimensional."""
    for n in (3, 4, 6):
        D1 = RNG.normal(size=(3, n))
        d = singularity_index(D1)
        for c in (0.5, 1.87, 10.0):
            assert np.isclose(singularity_index(c * D1), c**6 * d, rtol=1e-12)
            assert np.isclose(singularity_index(c * D1, h_bar=c), c**4 * d, rtol=1e-12)  # (4.71) as printed
            assert np.isclose(singularity_index(c * D1) / c**6, d, rtol=1e-12)


def test_orthogonality_index_is_the_d1_transpose_reading_4_73():
    """(4.73) prints L^T [D1]^T [D1] L, which needs [D1] L: (3, N) times (3,) is undefined for N != 3. The
    code reads it as |[D1]^T L|^2 = L^T [D1][D1]^T L, which scales as h^2, so (4.74)'s 1/h_bar^2 is right."""
    D1, L = RNG.normal(size=(3, 4)), RNG.normal(size=3)
    with pytest.raises(ValueError):
        D1 @ L  # noqa: B018  (the printed product is ill-formed)
    assert np.isclose(orthogonality_index(D1, L), (L @ D1 @ D1.T @ L) / (L @ L), rtol=1e-12)
    for c in (0.5, 1.87, 10.0):
        assert np.isclose(orthogonality_index(c * D1, L, h_bar=c), orthogonality_index(D1, L), rtol=1e-12)
