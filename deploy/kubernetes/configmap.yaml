# One cell's settings, mounted at /etc/grindvis (deployment.yaml):
#   grindvis.toml  read through GRINDVIS_CONFIG=/etc/grindvis/grindvis.toml
#   robot.toml     read through GRINDVIS_ROBOT=/etc/grindvis/robot.toml
# The pod does not restart when this changes: `kubectl -n grindvis rollout restart
# deployment/grindvis` after editing it (a restart drains in-flight RPCs first).
apiVersion: v1
kind: ConfigMap
metadata:
  name: grindvis-config
  labels:
    app.kubernetes.io/name: grindvis
    app.kubernetes.io/component: vision
data:
  grindvis.toml: |
    # grindvis serve settings (keys as in deploy/grindvis.toml; unknown keys stop the start).
    # listen, data_dir, scan_dir, robot, metrics_listen and log_format are set as
    # GRINDVIS_* variables in deployment.yaml; the environment beats this file, so change
    # them there.

    compute_concurrency = 1     # heavy jobs at once (each uses every compute thread)
    queue_length = 8            # jobs that may wait; beyond: RESOURCE_EXHAUSTED
    compute_threads = 0         # 0 = one per CPU the container may use (follows a CPU
                                # limit, not a request: on a shared node set it to 2)
    max_message_mb = 256        # a 2M-point scan is 24 MB packed, 48 MB with normals
    max_points = 5000000        # larger clouds: RESOURCE_EXHAUSTED
    model_cache_mb = 1024       # sample models kept in memory (LRU); the pod's memory
                                # limit (2Gi) assumes this budget — raise both together

    # Security — required before the port faces the plant network (NodePort/LoadBalancer).
    # The files come from Secrets projected into /etc/grindvis (see deployment.yaml):
    # tls_cert = "/etc/grindvis/tls/tls.crt"        # certificate chain, PEM
    # tls_key = "/etc/grindvis/tls/tls.key"         # private key, PEM
    # tls_client_ca = "/etc/grindvis/tls/ca.crt"    # mutual TLS: clients need a cert from this CA
    # tokens_file = "/etc/grindvis/tokens.toml"     # bearer tokens, roles operator / admin

  # The cell's robot model. This is the nominal example (deploy/robot/efort-er3a-c60.toml);
  # put your robot's data-sheet geometry here before calibrating a real cell.
  robot.toml: |
    # Robot model: EFORT ER3A-C60 class 6-axis arm (3 kg payload, ~600 mm reach).
    #
    # Craig's modified DH with Hayati's extra rotation β for nominally parallel axes
    # (DESIGN.md "Conventions"):
    #   ⁱ⁻¹ᵢT = RotX(α_{i−1}) · TransX(a_{i−1}) · RotY(β_i) · RotZ(θ_i + q_i) · TransZ(d_i)
    # Lengths in mm, angles in degrees. q_i is the controller's joint reading for joint i.
    #
    # The figures are the nominal geometry of an arm of this class, to run the service and its
    # examples. Before calibrating a real cell, replace them with your robot's data sheet:
    # calibration estimates small deviations from this table and cannot recover a wrong table.
    name = "efort-er3a-c60"
    mount_joint = 4            # the scanner rides on joint 4 (the forearm roll)

    [[joints]]                 # joint 1: base rotation about the vertical axis
    alpha_deg = 0.0            # α_0
    a_mm = 0.0                 # a_0
    theta_deg = 0.0            # θ_1 offset
    d_mm = 330.0               # d_1: shoulder height
    limits_deg = [-170.0, 170.0]

    [[joints]]                 # joint 2: shoulder
    alpha_deg = -90.0
    a_mm = 50.0
    theta_deg = -90.0
    d_mm = 0.0
    limits_deg = [-135.0, 90.0]

    [[joints]]                 # joint 3: elbow, nominally parallel to joint 2
    alpha_deg = 0.0
    a_mm = 270.0
    theta_deg = 0.0
    d_mm = 0.0
    beta_free = true           # Hayati's β_3 models a small tilt between axes 2 and 3
    limits_deg = [-80.0, 190.0]

    [[joints]]                 # joint 4: forearm roll, carries the scanner
    alpha_deg = -90.0
    a_mm = 70.0
    theta_deg = 0.0
    d_mm = 299.0
    limits_deg = [-190.0, 190.0]

    [[joints]]                 # joint 5: wrist bend
    alpha_deg = 90.0
    a_mm = 0.0
    theta_deg = 0.0
    d_mm = 0.0
    limits_deg = [-125.0, 125.0]

    [[joints]]                 # joint 6: flange
    alpha_deg = -90.0
    a_mm = 0.0
    theta_deg = 0.0
    d_mm = 74.0
    limits_deg = [-360.0, 360.0]
