"""Layout of the packed arrays shared by the controller and its compiled kernels.

The controller keeps its per-joint state and settings in a few packed arrays so that one
call into compiled code does a tick's array work. Kernels index them only through these
names (as ``vfkit.fixtures._prm`` does for the fixtures).
"""

# X (X_ROWS, n): joint state and reference
X_Q = 0  # measured joint value q (rad)
X_QD = 1  # filtered joint speed q̇ (rad/s)
X_QREF = 2  # desired joint value q_d (rad)
X_QDREF = 3  # desired joint speed q̇_d (rad/s)
X_QDDREF = 4  # desired joint acceleration q̈_d (rad/s²)
X_EINT = 5  # integral of the error ∫(q_d − q) dt (rad s)
X_EFILT = 6  # low-passed error q_d − q (rad), for the friction compensation's sign
X_ROWS = 7

# K (K_ROWS, n): per-joint gains and limits
K_KP = 0  # K_P (1/s²)
K_KD = 1  # K_D (1/s)
K_QMIN = 2  # lower joint limit (rad)
K_QMAX = 3  # upper joint limit (rad)
K_QDMAX = 4  # q̇_max (rad/s)
K_KI = 5  # K_I (1/s³)
K_VISC = 6  # viscous friction of the model (N m s/rad)
K_COUL_POS = 7  # Coulomb friction for q̇ > 0 (N m, > 0)
K_COUL_NEG = 8  # Coulomb friction for q̇ < 0 (N m, < 0)
K_QDDMAX = 9  # q̈_max (rad/s²): task-space joint acceleration and limit braking
K_LIM_K = 10  # soft joint-limit spring past the band (N m/rad), as the PD gains fade out
K_LIM_D = 11  # soft joint-limit brake on excess speed towards a limit (N m s/rad)
K_TAU_MAX = 12  # peak motor torque τ_max (N m)
K_LIM_HARD = 13  # spring past the limit itself, in every mode (N m/rad)
K_ROWS = 14

# Ms (M_ROWS, n): motor enable state
M_SCALE = 0  # soft-start scale of the feedback (PID) term, 0 → 1
M_TARGET = 1  # its target (1 enabled, 0 disabled)
M_SYNC = 2  # 1 while an enabled joint's q_d still slews to the measured q (brake on)
M_GATE = 3  # torque gate 0..1: 1 while the motor drives the joint (brake released)
M_HOLD = 4  # s left holding the torque after a brake command (brake engaging)
M_ROWS = 5

# flags (F_ROWS, n) bool
F_ENABLED = 0  # motor enabled
F_READY = 1  # enabled and the soft start finished
F_BRAKE = 2  # brake commanded on
F_ROWS = 3

# prm (P_SIZE,): scalars
P_DT = 0  # control period Δt (s)
P_SOFT_STEP = 1  # soft-start increment per tick (Δt / soft_start)
P_GAIN = 2  # gain scale s of the PID terms (0 in gravity compensation)
P_ORIENT_GAIN = 3  # orientation feedback gain k_o (1/s)
P_RHO = 4  # SR-inverse damping ρ far from singularities (eq. II.7)
P_VFILTER = 5  # velocity low-pass time constant (s)
P_ILIM = 6  # anti-windup clamp of ∫e dt (rad s)
P_FRIC = 7  # friction feed-forward fraction
P_FRIC_SPEED = 8  # speed scale v_s of the smooth Coulomb sign (rad/s)
P_TASK_ACC = 9  # task-space linear acceleration limit (m/s²)
P_TASK_WACC = 10  # task-space angular acceleration limit (rad/s²)
P_SIGMA_EPS = 11  # singular value below which the damping grows (ε of the SR inverse)
P_DAMP_MAX = 12  # damping λ_max at a singular value of zero
P_IDEAD = 13  # integrator deadband on |e| (rad)
P_ORIENT_ERR_MAX = 14  # largest orientation error the reference may run ahead (rad)
P_GATE_STEP = 15  # torque-gate decrement per tick after the brake hold (Δt / ramp)
P_LIM_BAND = 16  # soft-limit spring starts this far inside each joint limit (rad)
P_TORQUE_FAULT = 17  # |τ| beyond this multiple of τ_max (before saturation) is a fault
P_AFILTER = 18  # low-pass time constant of the task-space acceleration feed-forward (s)
P_FRIC_ERR = 19  # λ (1/s): the friction sign follows q̇_d + λ (q_d − q) (holds break stiction)
P_EFILTER = 20  # time constant of that error low-pass (s)
P_VSAT = 21  # master twists saturate at |v| ≤ this (m/s)
P_WSAT = 22  # and |ω| ≤ this (rad/s)
P_VREJ = 23  # master twists with |v| above this are rejected (m/s)
P_WREJ = 24  # or with |ω| above this (rad/s)
P_SIZE = 25

# W: the controller's workspace, one float64 buffer holding every array of the compiled tick,
# so that a call into compiled code passes one array instead of a dozen (each array argument
# costs the call about 50 ns). Blocks in this order (n = joints); the controller's named
# arrays are views into it, cut by vfkit.control._tick.ws_views.
W_BLOCKS = (
    ("X", X_ROWS, "n"),  # joint state and reference
    ("K", K_ROWS, "n"),  # gains and limits
    ("Ms", M_ROWS, "n"),  # motor state
    ("prm", P_SIZE, 1),  # scalars
    ("a", 1, "n"),  # commanded joint acceleration q̈ (rad/s²), the RNEA's input
    ("tau", 1, "n"),  # joint torques (N m)
    ("offset", 1, "n"),  # encoder offset from the potentiometers (rad)
    ("tw_raw", 1, 6),  # the master's twist as it arrived, copied
    ("tw", 1, 6),  # screened master (+ admittance) twist [v; ω]
    ("tw_d", 1, 6),  # the fixture's output twist
    ("tw_prev", 1, 6),  # slew-limited task twist of the last tick
    ("R_ref", 3, 3),  # reference orientation
    ("task_diag", 1, 4),  # σ_min, limit bound, orientation error, bad twist
    ("v_min", 1, 6),  # the SR inverse's singular-direction estimate
    ("force", 1, 3),  # the fixture's force feedback (N)
    ("diag", 1, 4),  # the fixture's status, k_soft, plane and curve distance
    ("qd_cmd", 1, "n"),  # the task step's joint rates before their shaping (rad/s)
)


def ws_size(n: int) -> int:
    """Length of the workspace W for ``n`` joints."""
    return sum(r * (n if c == "n" else c) for _, r, c in W_BLOCKS)


# task_step return bits
TASK_BAD_TWIST = 1  # the fixture's output was not finite: a stop was commanded
TASK_LAW_REFUSED = 2  # the active fixture returned status 0 on finite input

# finish_torque return codes
TAU_OK = 0
TAU_SATURATED = 1
TAU_NONFINITE = 2
TAU_OUT_OF_RANGE = 3
