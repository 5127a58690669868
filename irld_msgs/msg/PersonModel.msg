# One consistent estimate of a person's dynamics: what they can and cannot do on each tile
# type, with how sure that is (the irld_ros estimator's ~/person_model, latched).
#
# Arrays are row-major over (tile type k, action a, outcome o) with the sizes of
# tile_types, actions and outcomes (K, A = 5, O = 5):
#   probs[(k * A + a) * O + o] = P(outcome o | tile type k, intended action a)
#   action_identifiable[k * A + a]: the data inform (tile type k, action a)
# Before the first estimate: sequence -1, probs and prob_std NaN, every flag false.

std_msgs/Header header   # stamp: the newest transition the estimate used; frame_id: the map frame

int64 sequence           # sequence number of the newest transition the estimate used; -1 = no estimate yet
string method            # estimator: mle, ed, serd, neural
string status            # the last update's result, e.g. "ok: ed on 650 transitions, 41 iterations, converged=True"
bool converged           # the optimiser converged

string[] tile_types      # K tile-type names, in the map's order
string[] actions         # A intended actions: up, right, down, left, stay
string[] outcomes        # O relative outcomes, the same five moves

float64[] probs          # K * A * O: P(outcome | tile type, action)
float64[] prob_std       # K * A * O: Laplace standard deviation of each probability (NaN: not computed)
bool[] action_identifiable  # K * A: the data inform this (tile type, action)
bool[] identifiable      # K: every move (up, right, down, left) of this tile type is identified

float64 beta             # rationality coefficient of the fit (estimated, or the configured one)
float64 beta_std         # Laplace standard deviation of an estimated beta; NaN where beta was given
float64 gamma            # discount of the person's soft value iteration
string backup            # soft Bellman backup: boltzmann, lse or mellowmax

uint32 n_transitions     # transitions the estimate used
uint32 n_episodes        # episodes they came from
