"""The paper's numbers, for side-by-side reports.

Source: Sun, Yang, Zhou, Liu, Mangharam, "MEGA-DAgger: Imitation Learning with Multiple
Imperfect Experts" — Table II (removal ratios), Table III (MEGA-DAgger vs experts), Fig. 7
(collision counts) — and the authors' published evaluation data behind Fig. 6 (overtake /
collision rate per 100 training rollouts, mean of 5 trials). The authors clipped their rates so
that overtake + collision <= 1 and counted only ego–wall collisions; no DAgger/BC data were
published.
"""

from __future__ import annotations

CITATION = "Sun et al., MEGA-DAgger (paper / authors' published data)"

TABLE_II_REMOVAL_RATIO = {0.1: 0.22, 0.2: 0.25, 0.3: 0.28, 0.4: 0.32, 0.5: 0.34, 0.6: 0.38,
                          0.7: 0.49, 0.8: 0.57, 0.9: 0.69, 1.0: 0.82}

# name -> (collision mean, collision std, overtake mean, overtake std)
TABLE_III = {
    "mega-dagger": (0.212, 0.019, 0.781, 0.016),
    "expert-1": (0.340, 0.025, 0.657, 0.027),
    "expert-2": (0.401, 0.033, 0.594, 0.036),
    "expert-3": (0.291, 0.025, 0.706, 0.022),
    "expert-4": (0.392, 0.028, 0.605, 0.024),
    "expert-5": (0.317, 0.032, 0.681, 0.030),
    "experts-pooled": (0.348, 0.051, 0.649, 0.051),
}

FIG7_COLLISIONS_OF_200 = {"mega-dagger": 40, "expert-1": 71, "expert-2": 79, "expert-3": 51,
                          "expert-4": 79, "expert-5": 63}

FIG6_ROLLOUTS = (100, 200, 300, 400, 500, 600, 700, 800, 900, 1000)
# map -> method -> list of (overtake, collision) per FIG6_ROLLOUTS
FIG6 = {
    "Map 1": {
        "mega-dagger": [(.36, .63), (.55, .45), (.60, .40), (.59, .41), (.57, .43), (.57, .43),
                        (.56, .44), (.55, .44), (.55, .45), (.52, .48)],
        "hg-dagger-filter": [(.26, .74), (.35, .65), (.41, .59), (.45, .55), (.45, .55), (.45, .55),
                             (.43, .57), (.41, .59), (.40, .59), (.38, .61)],
        "hg-dagger": [(.09, .91), (.14, .86), (.16, .84), (.15, .84), (.14, .86), (.15, .85),
                      (.12, .88), (.13, .86), (.15, .85), (.14, .86)],
    },
    "Map 2": {
        "mega-dagger": [(.42, .57), (.63, .37), (.71, .29), (.70, .30), (.68, .32), (.64, .36),
                        (.63, .36), (.63, .37), (.59, .41), (.58, .42)],
        "hg-dagger-filter": [(.30, .70), (.43, .57), (.47, .53), (.54, .46), (.56, .44), (.51, .49),
                             (.47, .53), (.48, .52), (.46, .53), (.44, .55)],
        "hg-dagger": [(.12, .87), (.15, .85), (.17, .82), (.17, .83), (.16, .84), (.17, .83),
                      (.16, .83), (.15, .84), (.15, .84), (.15, .85)],
    },
}

CLAIMS = {
    "fig6_mega_minus_hg": 0.45,  # about 45 percentage points better than HG-DAgger
    "fig6_mega_minus_filter": 0.15,  # about 15 points better than HG-DAgger + filter
    "fig5_filter_beats_truncation": "HG-DAgger + filter beats random truncation for every P(U)",
    "appendix_best_beta": 70,
    "appendix_best_epsilon": 0.95,
}
