"""Gains shared by several controllers, declared once: one default, one bound, one meaning.

A controller lists the ones it uses among its keys (``controller.<key>`` in a scenario);
the schema, the docs and the validation all read these declarations. The P+d scheme's
coupling gains are not among them: its ``master_/slave_stiffness`` and ``_damping`` are
the four gains of its own law, tied together by its delay condition
(:mod:`.pd_damping`), with defaults chosen to meet it at the paper's largest delay.
"""

from ..keys import Key

__all__ = ["SLAVE_STIFFNESS", "SLAVE_DAMPING", "FORCE_SCALE", "FORCE_FILTER", "GRAVITY",
           "MASTER_DAMPING", "ASSUMED_FORWARD", "ASSUMED_BACKWARD", "ASSUMED_DELAYS",
           "POSTURE_STIFFNESS", "POSTURE_DAMPING", "POSTURE", "GRAVITY_MODELS",
           "POSTURE_LAWS", "POSTURE_LAW", "POSTURE_ENERGY", "CLASSICAL_POSTURE"]

GRAVITY_MODELS = ("exact", "model")
POSTURE_LAWS = ("passive", "euclidean")

SLAVE_STIFFNESS = Key("slave_stiffness", "float", 20.0,
                      "K_s of the slave's PD on the delayed master state (17), N/m",
                      low=0.0, low_open=True)
SLAVE_DAMPING = Key("slave_damping", "float", 2.0,
                    "B_s of the slave's PD on the delayed master state (17), N s/m", low=0.0)
FORCE_SCALE = Key("force_scale", "float", 1.0,
                  "R: the slave reproduces R f_h, the master shows f_e / R",
                  low=0.0, low_open=True)
FORCE_FILTER = Key("force_filter", "float", 0.0,
                   "time constant of a low-pass on the hand force the slave is to reproduce, s "
                   "(0: the paper's one-step law)", low=0.0)
GRAVITY = Key("gravity", "str", "exact",
              "parameters of the gravity compensation: the true ones, or the controllers' "
              "uncertain model", choices=GRAVITY_MODELS)
MASTER_DAMPING = Key("master_damping", "float", 5.0,
                     "B_m, local damping on the master, N s/m (default: the b the proposed "
                     "method imposes)", low=0.0)
ASSUMED_FORWARD = Key("assumed_forward", "float", None,
                      "forward delay the controller assumes, s", low=0.0, high=100.0,
                      default_doc="delay.forward")
ASSUMED_BACKWARD = Key("assumed_backward", "float", None,
                       "backward delay the controller assumes, s", low=0.0, high=100.0,
                       default_doc="delay.backward")
ASSUMED_DELAYS = (ASSUMED_FORWARD, ASSUMED_BACKWARD)
POSTURE_STIFFNESS = Key("posture_stiffness", "float", 25.0,
                        "K_p of the null-space posture PD of a redundant arm, 1/s^2 "
                        "(joint acceleration per rad)", low=0.0)
POSTURE_DAMPING = Key("posture_damping", "float", 10.0,
                      "K_d of the null-space posture PD of a redundant arm, 1/s", low=0.0)
POSTURE = (POSTURE_STIFFNESS, POSTURE_DAMPING)
# The classical schemes' posture torque (controllers/local.py, posture_torque;
# docs/derivation.md, section 9). The proposed scheme's local law does not use them.
POSTURE_LAW = Key("posture_law", "str", "passive",
                  "posture torque of a redundant arm under a classical scheme: 'passive', "
                  "projected with the model's dynamically consistent null-space projector, "
                  "its spring fed by an energy tank (passive whatever the model); "
                  "'euclidean', the pseudo-inverse projection (no passivity)",
                  choices=POSTURE_LAWS)
POSTURE_ENERGY = Key("posture_energy", "float", 1.0,
                     "capacity and initial level of the passive posture law's energy tank, "
                     "J: the most energy the posture term can ever give the arm (inf: no "
                     "tank, no guarantee)", low=0.0)
CLASSICAL_POSTURE = (*POSTURE, POSTURE_LAW, POSTURE_ENERGY)
