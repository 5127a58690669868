# Defaults of the estimator node (irld_ros/ros/estimator_node.py), generated from
# EstimatorConfig (irld_ros/core/config.py) and NodeSettings (irld_ros/node/settings.py)
# by python -m irld_ros.node.param_docs --write.
# Load with: ros2 run irld_ros estimator --ros-args --params-file config/estimator.yaml
# The key /** applies the values to a node of any name in any namespace
# (-r __ns:=/person1, -r __node:=tracker).  `ros2 param dump /person1/estimator` writes
# the key /person1/estimator, which loads only into a node of that exact name: change it
# to /** to load a dump into another node.
# Meaning, units, ranges and when a change applies: docs/parameters.md.
# QoS of the input readers (pose and action best effort, episode reliable): the standard
# qos_overrides.<topic>.subscription.{reliability,history,depth}, e.g.
# qos_overrides./person1/human/pose.subscription.reliability: "reliable" (docs/interfaces.md).
"/**":
  ros__parameters:
    # --- estimator (same settings as the offline CLI)
    method: "ed"  # estimator: mle (counts + prior), ed (thesis 2.2), serd (rewards and dynamics), neural (bilevel IRLD)
    beta: 5.0  # rationality coefficient beta of the Boltzmann policy (eq. 2.1); > 0; with estimate_beta the start and prior centre of its estimate
    estimate_beta: true  # ed: estimate beta jointly with the dynamics (log-normal prior centred on beta, which is also the start); false, and the other methods, use beta as given
    gamma: 0.9  # discount gamma of the soft Bellman equations (eq. 2.8); in (0, 1); with estimate_gamma the start and prior centre of its estimate
    estimate_gamma: true  # ed: estimate gamma jointly with the dynamics (logit-normal prior centred on gamma, which is also the start); false, and the other methods, use gamma as given
    backup: "lse"  # soft value backup: boltzmann (2.3), lse = weighted log-sum-exp (2.4), mellowmax (2.5)
    prior_strength: 0.01  # Dirichlet pseudo-counts per (tile type, action) toward the prior mean; >= 0 (0.01: chosen by held-out likelihood, see prior-study)
    pooling_strength: 1.0  # ed/serd: precision of the partial pooling of a tile type's four moves in the relative-outcome frame (an untaken action borrows from the others); 0 = off
    prior_kind: "nominal"  # prior mean: nominal (moves as intended with prior_slip) or uniform
    prior_slip: 0.2  # slip factor of the nominal prior mean; in [0, 1]
    population_prior: ""  # ed: path of a site's population model (irld-ros population): the robust prior of the tile types it names, taken per (tile type, action) only where the person's own data favour it (docs/site.md); empty = none
    vi_tol: 1.0e-10  # soft value iteration tolerance (sup-norm distance to the fixed point)
    max_iter: 500  # maximum optimiser iterations (L-BFGS for mle/ed/serd, outer steps for neural)
    multi_start: true  # ed: unobserved tile types also start as random and as blocked (cold fits, and warm fits once the data doubled); the highest J wins
    uncertainty: "laplace"  # per-parameter uncertainty: laplace (observed information) or none
    identifiable_share: 0.5  # a (tile type, action) is identifiable when the data give at least this share of its posterior information (a tile type when its four moves are)
    identifiable_std: 0.1  # a (tile type, action) is identifiable only if the Laplace std of its intended outcome's probability (identifiable_outcomes) is at most this; in (0, 1], 1 = no limit (0.1: chosen by irld-ros calibrate)
    pose_noise_identifiable_std: 0.07  # identifiable_std of an estimate fitted from noisy poses (the observation model's EM), where it is the smaller: the loosest limit at which no pose-noise class of irld-ros calibrate's validation seeds has more than 1 of 20 people with a false claim (at 0.1, up to 4 of 20: pose-only with noise 0.4)
    identifiable_outcomes: "intended"  # which outcome probabilities identifiable_std limits: intended (the action's intended outcome, what the capability map summarises) or all (every outcome, stricter)
    reward_prior_std: 5.0  # SERD: standard deviation of the zero-mean Gaussian prior on per-cell rewards
    seed: 0  # random seed (neural networks)
    device: "cpu"  # where the solves run: cpu = ed/serd in numpy, neural in torch on the CPU; torch-cpu = ed/serd in torch on CPU tensors (the GPU path, for tests); cuda = ed/serd soft Bellman and adjoint solves, the Laplace sensitivities' Krylov solves (large maps) and the neural networks on the GPU
    kernels: "auto"  # where ed/serd's soft Bellman backups and Krylov solves run on device cpu: numba = the compiled per-state kernels (irld_ros.core.kernels), numpy = the numpy reference, auto = numba where it imports, else numpy
    # --- node
    map_file: ""  # map YAML file (the core's grid format, a building map naming a nav2 map, or a nav2 map_server YAML, whose goal comes from the 'goal' topic: docs/maps.md) or a built-in map name (designed, random, unreachable); empty: use the 'map' OccupancyGrid and 'goal' topics (read-only)
    state_dir: ""  # directory of the crash-safe transition log and estimate snapshot, locked by the node while it runs; empty: $ROS_HOME/irld_ros/<namespace>/<node name> from the fully qualified node name (ROS_HOME defaults to ~/.ros) (read-only)
    frame_id: "map"  # frame of poses, actions and outputs when the map comes from map_file (read-only)
    resolution: 1.0  # cell edge length when the map comes from a grid map_file (a building map gives its own cell_size) (read-only)
    origin_x: 0.0  # map-frame x of the grid's bottom-left corner when the map comes from a grid map_file (a building map gives its own) (read-only)
    origin_y: 0.0  # map-frame y of the grid's bottom-left corner when the map comes from a grid map_file (a building map gives its own) (read-only)
    occupancy_tiles: "0:land,100:pit"  # OccupancyGrid value -> tile-type name, as 'value:name,...'; a grid with any other value is rejected; the map's tile types are the names of the values its cells have, in this order; unknown cells (-1) not mapped here are outside the person's world (read-only)
    goal_reward: 10.0  # reward per step in the goal cell of a map from the 'map' + 'goal' topics, or from a nav2 map_file + the 'goal' topic
    grid_wrap: false  # a map from the 'map' topic wraps around at its edges (thesis maps do; rooms do not) (read-only)
    region_tiles: "0:floor"  # 'regions' OccupancyGrid value -> tile-type name, as 'value:name,...' (a regions grid with any other value is rejected); once a regions message came, the 'map' topic is read as nav2 occupancy (100 wall, -1 unknown, else free) and the person grid built as for a building map (docs/maps.md) (read-only)
    cell_size: 0.0  # person cell edge of a map from the 'map' + 'regions' topics (coarsened as a building map); 0 = the map's own resolution (read-only)
    update_period: 0.0  # seconds between periodic updates when new transitions arrived; 0 = no periodic updates
    update_every: 0  # update after this many new transitions; 0 = off
    refit_when_idle: 5.0  # seconds without new transitions after a warm-started update, or after transitions no trigger fitted, before every buffered transition is fitted from scratch, as irld-ros estimate fits them (the published flags then do not depend on where a warm fit stopped); 0 = never (~/update_now always fits from scratch)
    update_on_episode_end: true  # update when an episode ends ('end' on human/episode, or a time gap)
    max_transitions: 100000  # bound of the transition buffer the updates fit; beyond it the oldest leave memory (counted), never the log on disk, and raising it brings them back
    max_pending: 100000  # bound of each pairing queue (poses or actions waiting for their partner); beyond it the oldest is dropped and counted; deep enough for one topic's backlog while the other's is still on its way (a node resumed after a pause takes them unevenly)
    forgetting_factor: 1.0  # weight lambda^n of a transition followed by n newer ones (Transitions.weight); 1 = never forget
    pairing_tolerance: 0.005  # largest header-stamp difference of a pose and the action paired with it
    episode_gap: 0.75  # a longer gap between consecutive samples ends the episode; about 1.5 step periods of a stream at the person's step rate (the 2 Hz of irld-ros simulate), so that a lost sample never joins two cells that are not one step apart
    step_period: 0.0  # time between the person's steps: a faster pose stream (a person tracker at 10-30 Hz) is thinned to one step per period, re-timed by each change of intended action (core.pairing rule 2); 0 = every sample is a step
    pose_only: false  # poses without actions (a person tracker): every pose is a sample whose action is unobserved, which the estimator marginalises; actions received are ignored
    pose_noise_std: 0.0  # standard deviation of a pose's position (m) for the observation model: > 0 = an episode's cells are hidden and fitted by EM over the poses (docs/model.md); 0 = each pose is in its nearest cell (a pose with a covariance of its own, pose_with_covariance, uses that)
    estimate_pose_noise: true  # with pose_noise_std 0: where the poses show noise (consecutive poses whose nearest cells no single move joins), estimate it from them and fit by EM over the poses (docs/model.md); false = each pose is in its nearest cell
    pose_with_covariance: false  # human/pose is geometry_msgs/PoseWithCovarianceStamped: each pose's standard deviation is sqrt((var_x + var_y) / 2) of its covariance (pose_noise_std where that is zero) and the observation model is on (read-only)
    reorder_window: 0.2  # how long a received sample or episode command waits before it joins its episode, so that an episode command published before a sample but received after it (it travels on a topic of its own) still applies first; 0 = at once
    max_future: 1.0  # samples stamped more than this ahead of the node's clock are rejected; one stamped ahead by less waits until a sample of its topic stamped after it comes or the clock passes its stamp, so the samples before it stay in order
    stay_speed: 0.05  # an intended speed below this is the action 'stay'
    diagnostics_period: 1.0  # seconds between /diagnostics messages (read-only)
    log_sync_period: 0.05  # seconds between fsyncs of the transition log (records are written at once, so SIGKILL loses none; this bounds loss on power failure) (read-only)
