"""Shank-and-foot inertial parameters from body mass, height and sex (de Leva 1996, Table 4).

The chapter's Table 2 gives I, m and l of the shank and foot "estimated by the
regression equations of de Leva" from body mass and height. de Leva (1996)
adjusts Zatsiorsky-Seluyanov's parameters: each segment's mass is a fraction of
body mass, its length a fraction of stature (de Leva's mean statures: 1741 mm
for men, 1735 mm for women), its centre of mass and radius of gyration a
fraction of its length.

The shank and foot form one rigid body hanging from the knee (the ankle at
90 deg, the foot relaxed): the shank's centre of mass is at 44.59 % (men) or
44.16 % (women) of the knee-to-ankle length; the foot's centre of mass is taken
on the shank's axis at the ankle (an assumption: the foot's centre lies a few
centimetres in front of and below the ankle, which de Leva's table does not
place relative to the shank). The moment of inertia about the knee adds each
segment's own inertia (radius of gyration, de Leva's "sagittal" column) and its
parallel-axis term.

Examples
--------
>>> p = de_leva_shank_foot(85.7, 1.75, "male")
>>> round(p.mass, 3), round(p.com_distance, 3), round(p.inertia, 3)
(4.885, 0.253, 0.415)
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DE_LEVA", "ShankFoot", "de_leva_shank_foot"]

DE_LEVA = {
    # mass fraction of body mass, length fraction of stature (length / de Leva's mean stature),
    # CM from the proximal end and sagittal radius of gyration as fractions of the segment length
    "male": {
        "shank": {"mass": 0.0433, "length": 434.0 / 1741.0, "com": 0.4459, "r_gyr": 0.255},
        "foot": {"mass": 0.0137, "length": 258.1 / 1741.0, "com": 0.4415, "r_gyr": 0.257},
    },
    "female": {
        "shank": {"mass": 0.0481, "length": 432.3 / 1735.0, "com": 0.4416, "r_gyr": 0.271},
        "foot": {"mass": 0.0129, "length": 228.3 / 1735.0, "com": 0.4014, "r_gyr": 0.299},
    },
}
"""de Leva (1996) Table 4 values used here (shank: knee to lateral malleolus; foot: heel to toe tip)."""


@dataclass(frozen=True)
class ShankFoot:
    """Inertial parameters of shank and foot about the knee.

    Attributes
    ----------
    inertia : I about the knee's flexion axis [kg m^2]
    mass : m [kg]
    com_distance : l, knee to the combined centre of mass [m]
    shank_length : knee to ankle [m]
    """

    inertia: float
    mass: float
    com_distance: float
    shank_length: float


def de_leva_shank_foot(body_mass: float, height: float, sex: str = "male", include_foot: bool = True) -> ShankFoot:
    """Shank-and-foot I, m, l about the knee from body mass [kg], height [m] and sex.

    Parameters
    ----------
    body_mass : [kg], 20-250
    height : stature [m], 1.0-2.5
    sex : ``"male"`` or ``"female"`` (de Leva's two tables)
    include_foot : add the foot (the chapter's "shank and foot"); False gives the shank alone

    Examples
    --------
    >>> s = de_leva_shank_foot(70.0, 1.70, "female", include_foot=False)
    >>> round(s.mass, 3), round(s.com_distance, 4)
    (3.367, 0.1871)
    """
    if not 20 <= body_mass <= 250:
        raise ValueError(f"body mass must be between 20 and 250 kg, got {body_mass:g}")
    if not 1.0 <= height <= 2.5:
        raise ValueError(f"height must be between 1.0 and 2.5 m, got {height:g} (give metres, not cm)")
    sex = sex.lower()
    if sex not in DE_LEVA:
        raise ValueError(f"sex must be 'male' or 'female', got '{sex}'")
    sh, ft = DE_LEVA[sex]["shank"], DE_LEVA[sex]["foot"]
    L_sh = sh["length"] * height
    m_sh = sh["mass"] * body_mass
    d_sh = sh["com"] * L_sh
    inertia = m_sh * ((sh["r_gyr"] * L_sh) ** 2 + d_sh**2)
    m, moment = m_sh, m_sh * d_sh
    if include_foot:
        L_f = ft["length"] * height
        m_f = ft["mass"] * body_mass
        inertia += m_f * ((ft["r_gyr"] * L_f) ** 2 + L_sh**2)
        m += m_f
        moment += m_f * L_sh
    return ShankFoot(inertia=float(inertia), mass=float(m), com_distance=float(moment / m), shank_length=float(L_sh))
