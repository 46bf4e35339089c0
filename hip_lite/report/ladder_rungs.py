"""The ladder's rungs: each one change to the scene, the data or the models, in the order they were made.

`hip_lite.report.ladder` measures a rung; a new change is a new `Rung` at the end of `RUNGS`.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Rung:
    name: str
    scene: str
    change: str          # what this rung adds to the one before, in words
    env: str | None = None       # the one domain the change is made in (None: every domain)
    task_level: bool = False     # it changes f_phi alone: plan success and the oracle-subgoal loop, which never read
                                 # f_phi, are the rung before's (`measure`)
    retrains: bool = False       # every model trained anew for it (its training minutes all count: `added_minutes`)
    scales: bool = False         # more data or more training of the same models, not a change of design (`cost_lines`)


RUNGS = (
    Rung("released", "legacy", "the first release: legacy scene, 1,000 training tasks, refit pick / place head"),
    Rung("compliant cup", "compliant", "the suction cup engages a surface up to 2.5 cm under its face (same models)"),
    Rung("larger objects", "calibrated", "objects 1.25x larger, tolerances in proportion; every model retrained",
         retrains=True),
    Rung("sub-cell maps", "calibrated", "the pick / place head fitted to where in its cell each point is, not the cell"),
    Rung("maps in training", "calibrated", "the video model trained on reading the demonstrations' own sub-cell maps"),
    Rung("point maps", "calibrated", "the planner reads the head's maps as the sub-cell map of the point each names"),
    Rung("wider head", "calibrated", "the pick / place head's keys see 65 pixels, the whole brown box (was 17)"),
    Rung("more f_phi data", "calibrated", "f_phi trained on the rows of 4,000 seen tasks (was 1,000)", scales=True),
    Rung("scene targets", "calibrated", "f_phi also learns what the scene shows: which colours stand as blocks and bowls "
                                        "(paint-block), which objects are in the brown box and which are dirty (object-arrange)"),
    Rung("own statistics", "calibrated", "p_psi and the video model normalise with their own training data's statistics "
                                         "(started from legacy releases, they had kept the legacy scene's)"),
    Rung("second f_phi cycle", "calibrated", "f_phi trains a second cycle of 3,000 steps from its first's weights (its "
                                             "loss was still falling)", env="object-arrange", task_level=True, scales=True),
    Rung("four f_phi cycles", "calibrated", "f_phi trains two more cycles of 3,000 steps, each from the last one's weights "
                                            "(its loss still fell: 0.84 after the second, 0.46 after the third)",
         env="object-arrange", task_level=True, scales=True),
    Rung("pixel tokens", "calibrated", "f_phi trains a fifth cycle with its image tokens also reading the pixels through "
                                       "convolutions trained with it, started at zero (the dirty target shows only as a few "
                                       "yellow pixels)",
         env="object-arrange", task_level=True),
    Rung("grown f_phi data", "calibrated", "f_phi trains a sixth cycle on the rows of 12,000 more seen tasks (~52,000 rows; "
                                           "after five cycles it had learned its 16,000 by heart, loss 0.16)",
         env="object-arrange", task_level=True, scales=True),
    Rung("grown video data", "calibrated", "the video model trains on from its release on D_video grown by the clips "
                                           "of 6,000 more seen tasks (~28,000 clips; was 3,987)",
         env="object-arrange", scales=True),
    Rung("grown video data (paint-block)", "calibrated", "the video model trains on from its release on D_video grown "
                                                         "by the clips of 6,000 more seen tasks (32,986 clips; was 4,709)",
         env="paint-block", scales=True),
    Rung("longer video training (paint-block)", "calibrated", "the video model trains 45 more minutes on the grown "
                                                              "D_video (its loss was still falling: 0.28 at step 20,181)",
         env="paint-block", scales=True),
    Rung("grown f_phi data and recovery rows (paint-block)", "calibrated",
         "f_phi trains a second cycle on the rows of the 6,000 seen tasks D_video grew by and of 2,000 tasks' recovery "
         "clips, scenes a noisy execution leaves (after 5,000 steps it had learned its rows by heart, loss 0.10)",
         env="paint-block", task_level=True, scales=True),
    Rung("longer video training (object-arrange)", "calibrated", "the video model trains 45 more minutes on the grown "
                                                                 "D_video (its loss was still falling: 0.37 at step 13,695)",
         env="object-arrange", scales=True),
    Rung("recovery rows (object-arrange)", "calibrated",
         "f_phi trains a seventh cycle on its grown rows and the rows of 2,000 tasks' recovery clips, scenes a noisy "
         "execution leaves (after a failed plan 68 % of its choices had been no valid next step)",
         env="object-arrange", task_level=True, scales=True),
    Rung("video data past 50,000 clips (object-arrange)", "calibrated",
         "the video model trains on from its release for 45 minutes on D_video grown by the clips of 6,000 more seen "
         "tasks (52,035 clips; was 27,996)", env="object-arrange", scales=True),
    Rung("video data past 50,000 clips (paint-block)", "calibrated",
         "the video model trains on from its release to its budget of 48,000 steps on D_video grown by the clips of "
         "4,000 more seen tasks (51,916 clips; was 32,986)", env="paint-block", scales=True),
    Rung("video training to its budget (object-arrange)", "calibrated",
         "the video model trains on from its release to its budget of 32,000 steps on the same 52,035 clips (it had "
         "trained 27,425; its loss was still falling)", env="object-arrange", scales=True),
    Rung("more recovery rows (paint-block)", "calibrated",
         "f_phi trains a third cycle on its grown rows and the rows of 4,000 tasks' recovery clips (was 2,000; 113 of "
         "hip's 142 invalid choices had come after a failed plan)", env="paint-block", task_level=True, scales=True),
)
