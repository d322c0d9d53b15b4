"""Linear elastic material in 2D: Lame parameters for plane strain or plane stress, in MPa.

Units: moduli arrive in kPa (the file boundary) and leave in MPa = N/mm^2, so that with
lengths in mm the forces come out in N.

- Plane strain (a thick block, epsilon_zz = 0): ``lambda = E nu / ((1 + nu)(1 - 2 nu))``.
- Plane stress (a thin sheet, sigma_zz = 0): ``lambda* = 2 lambda mu / (lambda + 2 mu)
  = E nu / (1 - nu^2)``.
- Both: ``mu = E / (2 (1 + nu))``.
"""

from __future__ import annotations

__all__ = ["lame_parameters_mpa"]


def lame_parameters_mpa(
    youngs_modulus_kpa: float, poisson_ratio: float, plane: str = "strain"
) -> tuple[float, float]:
    """Lame parameters (lambda, mu) in MPa for a 2D model.

    Parameters
    ----------
    youngs_modulus_kpa : float
        Young's modulus, kPa (> 0).
    poisson_ratio : float
        0 <= nu < 0.5.
    plane : {"strain", "stress"}

    Examples
    --------
    >>> lam, mu = lame_parameters_mpa(30.0, 0.25)
    >>> round(lam, 6), round(mu, 6)
    (0.012, 0.012)
    >>> lam_s, _ = lame_parameters_mpa(30.0, 0.25, "stress")
    >>> round(lam_s, 6)  # E nu / (1 - nu^2)
    0.008
    """
    if youngs_modulus_kpa <= 0.0 or not 0.0 <= poisson_ratio < 0.5:
        raise ValueError(
            f"E = {youngs_modulus_kpa} kPa, nu = {poisson_ratio}: need E > 0 and 0 <= nu < 0.5"
        )
    E = youngs_modulus_kpa * 1e-3
    nu = poisson_ratio
    mu = E / (2.0 * (1.0 + nu))
    lam = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    if plane == "strain":
        return lam, mu
    if plane == "stress":
        return 2.0 * lam * mu / (lam + 2.0 * mu), mu
    raise ValueError(f"plane {plane!r} is not 'strain' or 'stress'")
