openapi: 3.1.0
info:
  title: scenecast
  version: 0.1.0
  description: |
    Probabilistic traffic scene prediction (Hu, Zhan, Tomizuka, ITSC 2018). For each target
    vehicle of a highway scene: the weight of every Dynamic Insertion Area (DIA), the
    distribution of when (TTLC) and where it enters, and joint trajectories of the vehicle and
    the reference vehicle it interacts with, sampled by the paper's Algorithm 1.

    Frame and units: SI. `x` is lateral (m from the left road edge, growing to the right), `y`
    is longitudinal (m along the direction of travel) and is the vehicle's FRONT centre, as
    NGSIM `Local_Y`. Lanes count from 1 at the left. Trajectory point k is at t = (k + 1) * dt.

    Errors: every 4xx/5xx body is an `Error`. 400 malformed JSON or an unreadable body; 401
    missing bearer token (only when the server is given one); 408 body not received within the
    body timeout; 413 body too large; 415 not `application/json`; 422 a field is wrong, the scene
    contradicts itself, or the request is over a limit (the body names the field, and for the
    cost and response-size limits what to reduce); 503 not ready, overloaded, over the compute
    budget or past the deadline (with `Retry-After`). Messages are cut at 512 bytes.

    Admission: the body is read first (within the body timeout), then validated, then the
    request takes a concurrency slot and its share of the compute budget; either refusal is
    immediate. A request past its deadline, or whose client disconnects, is cancelled: its
    workers stop within a roll-out step. `GET /model` lists every limit in force.

    Security: the default bind is 0.0.0.0 (for a container's port mapping); beside a planner on
    one host bind 127.0.0.1, or put a proxy in front. With `--api-token` / `SCENECAST_API_TOKEN`,
    `/predict` and `/model` require `Authorization: Bearer <token>`; probes and `/metrics` stay
    open.
paths:
  /predict:
    post:
      summary: Predict the insertion areas and joint trajectories of target vehicles.
      requestBody:
        required: true
        content:
          application/json:
            schema: { $ref: '#/components/schemas/PredictRequest' }
            examples:
              one_target:
                summary: The paper's figure - a target in lane 2 with neighbours on both sides.
                value:
                  scene:
                    road: { lane_markings: [0.0, 3.6, 7.2, 10.8, 14.4] }
                    vehicles:
                      - { id: 1, x: 5.4, y: 100.0, speed: 20.0, acceleration: 0.3, lateral_velocity: -0.2 }
                      - { id: 2, x: 1.8, y: 92.0, speed: 22.0 }
                      - { id: 3, x: 1.8, y: 125.0, speed: 21.0 }
                      - { id: 5, x: 5.5, y: 130.0, speed: 18.5 }
                      - { id: 6, x: 9.0, y: 108.0, speed: 17.0, length: 12.0, width: 2.5 }
                      - { id: 7, x: 9.1, y: 80.0, speed: 18.0 }
                  targets: [1]
                  samples: 32
                  seed: 7
                  output: { samples_per_area: 2, decimals: 2 }
              planner_round_trip:
                summary: A planner's cycle - what will vehicle 1 do if the ego (vehicle 2) keeps its speed, or brakes? Vehicle 1 comes with its last second of track, and a what-if fixes when it would pass.
                value:
                  scene:
                    road: { lane_markings: [0.0, 3.6, 7.2, 10.8, 14.4] }
                    vehicles:
                      - { id: 1, x: 5.4, y: 100.0, history: { t: [-1, -0.9, -0.8, -0.7, -0.6, -0.5, -0.4, -0.3, -0.2, -0.1], x: [5.6, 5.58, 5.56, 5.54, 5.52, 5.5, 5.48, 5.46, 5.44, 5.42], y: [80.15, 82.121, 84.096, 86.073, 88.054, 90.037, 92.024, 94.013, 96.006, 98.001] } }
                      - { id: 2, x: 1.8, y: 92.0, speed: 22.0 }
                      - { id: 3, x: 1.8, y: 125.0, speed: 21.0 }
                      - { id: 5, x: 5.5, y: 130.0, speed: 18.5 }
                      - { id: 6, x: 9.0, y: 108.0, speed: 17.0, length: 12.0, width: 2.5 }
                      - { id: 7, x: 9.1, y: 80.0, speed: 18.0 }
                  targets: [1]
                  samples: 32
                  seed: 7
                  ego:
                    id: 2
                    plans:
                      - { name: keep_speed, x: [1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8], y: [94.2, 96.4, 98.6, 100.8, 103, 105.2, 107.4, 109.6, 111.8, 114, 116.2, 118.4, 120.6, 122.8, 125, 127.2, 129.4, 131.6, 133.8, 136], speed: [22, 22, 22, 22, 22, 22, 22, 22, 22, 22, 22, 22, 22, 22, 22, 22, 22, 22, 22, 22] }
                      - { name: brake, x: [1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8, 1.8], y: [94.19, 96.34, 98.47, 100.56, 102.62, 104.66, 106.66, 108.64, 110.58, 112.5, 114.38, 116.24, 118.06, 119.86, 121.62, 123.36, 125.06, 126.74, 128.38, 130], speed: [21.7, 21.4, 21.1, 20.8, 20.5, 20.2, 19.9, 19.6, 19.3, 19, 18.7, 18.4, 18.1, 17.8, 17.5, 17.2, 16.9, 16.6, 16.3, 16] }
                  what_if:
                    - { target: 1, overrides: [{ area: 2, ttlc: 2.0 }] }
                  output: { samples_per_area: 2, decimals: 2 }
      responses:
        '200':
          description: Predictions, one per target in request order.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/PredictResponse' }
        '400': { $ref: '#/components/responses/Error' }
        '401': { $ref: '#/components/responses/Error' }
        '408': { $ref: '#/components/responses/Error' }
        '413': { $ref: '#/components/responses/Error' }
        '415': { $ref: '#/components/responses/Error' }
        '422': { $ref: '#/components/responses/Error' }
        '503': { $ref: '#/components/responses/Unavailable' }
  /viewer:
    get:
      summary: 'A page for people: load or paste a scene (the examples are built in), post it, and see the road, the vehicles, each target''s areas by weight, the sampled trajectories, TTLC densities and redraws. Self-contained: nothing is loaded from outside this server.'
      responses:
        '200':
          description: The viewer page.
          content:
            text/html:
              schema: { type: string }
  /healthz:
    get:
      summary: Liveness; 200 as long as the process serves HTTP.
      responses:
        '200':
          description: Alive.
          content:
            application/json:
              schema:
                type: object
                additionalProperties: false
                required: [status]
                properties:
                  status: { const: ok }
  /readyz:
    get:
      summary: Readiness; 200 once the models are loaded, 503 before (or if loading failed).
      responses:
        '200':
          description: Models loaded.
          content:
            application/json:
              schema:
                type: object
                additionalProperties: false
                required: [status, model_version]
                properties:
                  status: { const: ready }
                  model_version: { type: string }
        '503':
          description: Loading, failed to load, or draining after SIGTERM.
          content:
            application/json:
              schema:
                type: object
                additionalProperties: false
                required: [status]
                properties:
                  status: { enum: [loading, failed, draining] }
                  error: { type: string }
  /metrics:
    get:
      summary: Prometheus metrics (text exposition format).
      description: |
        scenecast_requests_total{status}, scenecast_request_duration_seconds (histogram),
        scenecast_requests_in_flight, scenecast_samples_total{model},
        scenecast_redraws_total{model,kind=step|trajectory}, scenecast_decoder_calls_total{model},
        scenecast_response_bytes and scenecast_response_encode_seconds (histograms),
        scenecast_model_info{version}, scenecast_http_responses_total{status} (every route,
        404/405 included), scenecast_unavailable_total{cause} (each 503 by error kind:
        overloaded, over_budget, deadline_exceeded, not_ready),
        scenecast_cancelled_total{cause=client_gone} (computations whose client went away),
        scenecast_idle_connections_closed_total (keep-alives closed idle, not errors),
        scenecast_connection_errors_total{kind=header_timeout|headers_too_large|bad_request|incomplete|io|accept}
        (protocol-level refusals such as 431 and 400 that never reach a route),
        scenecast_connections_open, scenecast_out_of_distribution_targets_total,
        scenecast_out_of_distribution_inputs_total{feature} and
        scenecast_beyond_calibration_targets_total (targets answered with less than the whole
        real-road calibration: calibration_strength below 1). Redraw rate per motion model =
        rate(scenecast_redraws_total) / rate(scenecast_samples_total).
      responses:
        '200':
          description: Metrics.
          content:
            text/plain:
              schema: { type: string }
  /model:
    get:
      summary: Metadata of the loaded models and the request limits in force.
      responses:
        '200':
          description: Model metadata.
          content:
            application/json:
              schema: { $ref: '#/components/schemas/ModelInfo' }
        '401': { $ref: '#/components/responses/Error' }
        '503': { $ref: '#/components/responses/Unavailable' }
  /openapi.yaml:
    get:
      summary: This document.
      responses:
        '200':
          description: The OpenAPI description (a YAML document, which parses to an object).
          content:
            application/yaml:
              schema: { type: object, required: [openapi, paths] }
components:
  responses:
    Error:
      description: The request was refused; the body says why and, where it applies, which field.
      content:
        application/json:
          schema: { $ref: '#/components/schemas/Error' }
    Unavailable:
      description: Not ready, overloaded, over the compute budget, or past the deadline. Retry after the given seconds.
      headers:
        Retry-After:
          schema: { type: integer }
      content:
        application/json:
          schema: { $ref: '#/components/schemas/Error' }
  schemas:
    Error:
      type: object
      additionalProperties: false
      required: [error]
      properties:
        error:
          type: object
          additionalProperties: false
          required: [kind, message]
          properties:
            kind:
              enum: [malformed_json, bad_body, body_timeout, unsupported_media_type, unauthorized,
                     invalid_field, limit_exceeded, payload_too_large, overloaded, over_budget, data,
                     deadline_exceeded, cancelled, not_ready, model, inference, io, not_found,
                     method_not_allowed]
            message: { type: string }
            field:
              type: string
              description: JSON path of the offending field, e.g. `scene.vehicles[2].x`.
    Vehicle:
      type: object
      additionalProperties: false
      required: [id, x, y]
      description: >-
        A vehicle's state, given (speed, lateral_velocity, acceleration) or tracked from its
        history. `speed` is required unless `history` is given. When both are given the
        history wins: the state (x, y, speed, lateral_velocity, acceleration) is the causal
        tracker's estimate at t = 0 - the forward EKF the data path runs, so that the features
        are computed as in training - and the given speed, lateral_velocity and acceleration are
        not used; x and y are the last measurement of the track.
      properties:
        id: { type: integer, minimum: 0, description: 'Unique within the scene.' }
        x: { type: number, description: 'Lateral centre (m); within 1 m of the road.' }
        y: { type: number, description: 'Longitudinal front position (m), |y| <= 1e6.' }
        speed: { type: [number, 'null'], minimum: -0.5, maximum: 90, description: 'm/s; down to -0.5 (tracker noise on a stopped vehicle) is taken as 0. Required unless `history` is given.' }
        lateral_velocity: { type: number, default: 0, minimum: -10, maximum: 10 }
        acceleration: { type: number, default: 0, minimum: -20, maximum: 20 }
        length: { type: number, default: 4.5, minimum: 0.5, maximum: 40 }
        width: { type: number, default: 1.8, minimum: 0.3, maximum: 5 }
        lane: { type: [integer, 'null'], minimum: 1, description: 'Derived from x when absent. When given, x must lie within the lane or at most 1 m outside its markings (a lane change straddles the marking); otherwise 422.' }
        history: { anyOf: [{ $ref: '#/components/schemas/History' }, { type: 'null' }] }
    History:
      type: object
      additionalProperties: false
      required: [t, x, y]
      description: >-
        Positions measured before the snapshot (0.1 s apart in the data the models learnt from;
        gaps allowed); the vehicle's own x, y are the measurement at t = 0. Times must increase
        strictly and stay below 0; a step faster than 90 m/s is a jump (422 naming the point).
      properties:
        t: { type: array, minItems: 1, maxItems: 100, items: { type: number, minimum: -10, exclusiveMaximum: 0 }, description: 'Seconds relative to the snapshot.' }
        x: { type: array, minItems: 1, maxItems: 100, items: { type: number }, description: 'Lateral centres (m), one per time.' }
        y: { type: array, minItems: 1, maxItems: 100, items: { type: number }, description: 'Front positions (m), one per time.' }
    Plan:
      type: object
      additionalProperties: false
      required: [x, y, speed]
      description: >-
        One candidate plan of the ego: its states at t = 0.1, 0.2, ... s (point k at (k + 1)
        0.1 s, like the points of a returned track), up to the longest horizon; points past
        the request's horizon are not used, and a plan shorter than it is held at its last speed
        and lateral position. Speeds 0-90 m/s; a point more than 9 m (0.1 s at 90 m/s) from the
        one before - the first from the ego's position - is a jump (422 naming the point).
      properties:
        name: { type: [string, 'null'], maxLength: 64, description: 'Echoed in the response.' }
        x: { type: array, minItems: 1, maxItems: 80, items: { type: number } }
        y: { type: array, minItems: 1, maxItems: 80, items: { type: number } }
        speed: { type: array, minItems: 1, maxItems: 80, items: { type: number, minimum: 0, maximum: 90 } }
    Ego:
      type: object
      additionalProperties: false
      required: [id, plans]
      description: >-
        The autonomous car and its candidate plans. The response then carries, beside the
        predictions without a plan, one prediction set per plan (`plans`, in this order). In
        every area in which the ego takes part - as the reference vehicle, as an observed vehicle
        of the motion model (the predicted vehicle's leader, the gap's follower, the reference's
        leader) or as the leader after a pass - the ego follows the plan instead of the decoder's
        reference action, and the predicted vehicle's actions are decoded from conditions that
        hold the planned ego state at every step; its feasibility and final-state checks still
        apply. Areas without the ego carry the samples without a plan. SIMP and the areas are
        computed once for all plans, and SIMP's weights are not re-weighted by a plan. Seeds: a
        plan's samples depend on the seed and the plan only (every set draws from the same
        per-area streams), so two plans in one request give what two single-plan requests with
        the same seed give. The ego is not predicted: it is left out of the default targets and
        refused as a named one.
      properties:
        id: { type: integer, minimum: 0, description: 'A vehicle of the scene.' }
        plans: { type: array, minItems: 1, maxItems: 8, items: { $ref: '#/components/schemas/Plan' } }
    AreaOverride:
      type: object
      additionalProperties: false
      required: [area]
      properties:
        area: { type: integer, minimum: 1, maximum: 5, description: 'An existing area of the target (a masked one is 422).' }
        model:
          enum: [yield, pass, null]
          description: >-
            The motion model to use instead of the area's own (lane-change areas). A forced yield
            enters the gap behind the area's reference vehicle, a forced pass the gap ahead of
            it, each observing the vehicles that model observes; the final-state check is off for
            the area (SIMP's destination distribution describes its own model). Forcing yield
            needs a real reference vehicle.
        ttlc: { type: [number, 'null'], minimum: 0.1, maximum: 30, description: 'T (s) for every sample instead of a draw from the TTLC distribution (lane-change areas); at most sampler.max_ttlc.' }
    WhatIf:
      type: object
      additionalProperties: false
      required: [target]
      description: >-
        What-if options of one target, as in the paper's robustness tests. The response marks
        what they changed in each area's `overridden`.
      properties:
        target: { type: integer, minimum: 0, description: 'One of the request''s targets, once.' }
        areas: { type: [array, 'null'], minItems: 1, maxItems: 5, items: { type: integer, minimum: 1, maximum: 5 }, description: 'Sample only these existing areas; the weights are renormalised over them.' }
        weights: { type: [array, 'null'], minItems: 5, maxItems: 5, items: { type: number, minimum: 0 }, description: 'Weights instead of SIMP''s, in area order; 0 for masked areas, not all 0; normalised.' }
        overrides: { type: array, maxItems: 5, items: { $ref: '#/components/schemas/AreaOverride' } }
    Scene:
      type: object
      additionalProperties: false
      required: [road, vehicles]
      properties:
        road:
          type: object
          additionalProperties: false
          required: [lane_markings]
          properties:
            lane_markings:
              type: array
              minItems: 2
              maxItems: 13
              items: { type: number }
              description: Left road edge, every lane marking, right road edge (m); every lane between 2 and 6 m wide. Two vehicles in one place (centres closer laterally than half the narrower width, sharing more than half the shorter length) are refused with 422.
        vehicles:
          type: array
          minItems: 1
          maxItems: 256
          items: { $ref: '#/components/schemas/Vehicle' }
    SamplerOptions:
      type: object
      additionalProperties: false
      properties:
        min_weight: { type: number, default: 0.01, minimum: 0, exclusiveMaximum: 1, description: 'Areas below this weight get no samples.' }
        final_density_epsilon: { type: number, default: 0.0001, minimum: 0, description: 'Redraw a trajectory whose final y_s has p(y_s | y_t = T) below this (1/m).' }
        max_step_redraws: { type: integer, default: 10, minimum: 0, maximum: 100 }
        max_sample_redraws: { type: integer, default: 5, minimum: 0, maximum: 20 }
        max_ttlc_redraws: { type: integer, default: 20, minimum: 0, maximum: 100 }
        max_ttlc: { type: number, default: 10, minimum: 0.1, maximum: 30 }
        limits:
          type: object
          additionalProperties: false
          properties:
            max_accel: { type: number, default: 4, exclusiveMinimum: 0, maximum: 20 }
            max_decel: { type: number, default: 8, exclusiveMinimum: 0, maximum: 20 }
            max_lateral_speed: { type: number, default: 3, exclusiveMinimum: 0, maximum: 10 }
            max_lateral_accel: { type: number, default: 4, exclusiveMinimum: 0, maximum: 20, description: 'Largest change of lateral speed per second (m/s^2) a decoder step may make.' }
    OutputOptions:
      type: object
      additionalProperties: false
      properties:
        samples_per_area: { type: [integer, 'null'], minimum: 0, default: null, description: 'Trajectories returned per area; null = all, 0 = none.' }
        fields:
          type: array
          items: { enum: [x, y, speed] }
          default: [x, y, speed]
        include_reference: { type: boolean, default: true }
        summaries: { type: boolean, default: true, description: 'Per-step mean and covariance of the predicted vehicle''s position.' }
        decimals: { type: [integer, 'null'], minimum: 0, maximum: 6, default: null, description: 'Decimal places kept in returned trajectory points (m, m/s); null keeps every digit of the f32. 2 makes the default 16-target response about a third smaller.' }
    PredictRequest:
      type: object
      additionalProperties: false
      required: [scene]
      properties:
        scene: { $ref: '#/components/schemas/Scene' }
        targets:
          type: [array, 'null']
          items: { type: integer, minimum: 0 }
          minItems: 1
          maxItems: 32
          uniqueItems: true
          description: Vehicle ids to predict (each in the scene, once); every vehicle when absent.
        samples: { type: integer, minimum: 1, maximum: 1024, default: 128, description: 'N_s per target.' }
        horizon: { type: number, minimum: 0.1, maximum: 8, default: 4, description: 'Seconds.' }
        seed: { type: [integer, 'null'], minimum: 0, description: 'Same seed, same response. Random (and reported) when absent; a server-chosen seed is below 2^53, so a client reading numbers as doubles can send it back. Seeds of your own above 2^53 - 1 work but do not survive such clients.' }
        sampler: { $ref: '#/components/schemas/SamplerOptions' }
        output: { $ref: '#/components/schemas/OutputOptions' }
        ego: { anyOf: [{ $ref: '#/components/schemas/Ego' }, { type: 'null' }] }
        what_if: { type: array, maxItems: 32, items: { $ref: '#/components/schemas/WhatIf' } }
    Redraws:
      type: object
      additionalProperties: false
      required: [ttlc, ttlc_clamped, step, step_clamped, overlap, final_state, exhausted, decoder_calls]
      properties:
        ttlc: { type: integer, description: 'TTLC draws outside [dt, max_ttlc] redrawn.' }
        ttlc_clamped: { type: integer }
        step: { type: integer, description: 'Infeasible actions redrawn (past a kinematic limit, a negative speed, an overlap, or a vehicle leaving the road or drifting towards its edge faster than it could stop).' }
        step_clamped: { type: integer, description: 'Actions clamped into the limits after redraws ran out.' }
        overlap: { type: integer, description: 'Trajectories redrawn because the two vehicles overlapped.' }
        final_state: { type: integer, description: 'Trajectories redrawn by the final-state density check.' }
        exhausted: { type: integer, description: 'Samples kept although their last attempt still failed a check.' }
        decoder_calls: { type: integer }
    Component1:
      type: object
      additionalProperties: false
      required: [alpha, mu, sigma]
      properties:
        alpha: { type: number }
        mu: { type: number }
        sigma: { type: number }
    Component2:
      type: object
      additionalProperties: false
      required: [alpha, mu, sigma, rho]
      properties:
        alpha: { type: number }
        mu: { type: array, items: { type: number }, minItems: 2, maxItems: 2, description: '[y_s, y_t]' }
        sigma: { type: array, items: { type: number }, minItems: 2, maxItems: 2 }
        rho: { type: number }
    Distribution1:
      type: object
      additionalProperties: false
      required: [mean, std, quantiles, components]
      properties:
        mean: { type: number }
        std: { type: number }
        quantiles: { type: array, items: { type: number }, minItems: 3, maxItems: 3, description: '10 %, 50 %, 90 %' }
        components: { type: array, items: { $ref: '#/components/schemas/Component1' } }
    Track:
      type: object
      additionalProperties: false
      description: 'One vehicle of a sample over the whole horizon: horizon / dt points, point k at t = (k + 1) dt.'
      properties:
        x: { type: array, items: { type: number } }
        y: { type: array, items: { type: number } }
        speed: { type: array, items: { type: number } }
    Sample:
      type: object
      additionalProperties: false
      required: [ttlc, reached, pred]
      properties:
        ttlc: { type: number, description: 'Sampled time to lane change T (s); the horizon for keep.' }
        reached: { type: boolean, description: 'Whether T is within the horizon (the final-state check then applied at step T).' }
        insertion_step:
          type: integer
          minimum: 1
          description: >-
            Lane-change samples that inserted within the horizon: index of the first point after
            the insertion (the first step at or after T at which the predicted vehicle's centre is
            past the lane mark; the pass-without-time model, which does not see T, at its first
            step past the mark). Points before it come from the area's motion model; from it on
            the keep model carries the vehicle on in the target lane behind its new leader (the
            reference for yield; for pass the vehicle ahead of the reference, virtual if none,
            the reference then following the predicted vehicle). Absent for keep and when the
            sample did not insert within the horizon.
        pred: { $ref: '#/components/schemas/Track' }
        ref: { $ref: '#/components/schemas/Track' }
    StepSummary:
      type: object
      additionalProperties: false
      required: [t, n, x, y, cov]
      properties:
        t: { type: array, items: { type: number } }
        n: { type: array, items: { type: integer } }
        x: { type: array, items: { type: number } }
        y: { type: array, items: { type: number } }
        cov:
          type: array
          items: { type: array, items: { type: number }, minItems: 3, maxItems: 3 }
          description: '[xx, xy, yy] per step (m^2).'
    Reference:
      type: object
      additionalProperties: false
      required: [id, virtual, x, y, speed]
      properties:
        id: { type: [integer, 'null'] }
        virtual: { type: boolean, description: 'A virtual vehicle stands for an open gap: 100 m behind P in an empty adjacent lane, or 100 m ahead when P has no leader.' }
        x: { type: number }
        y: { type: number }
        speed: { type: number }
    AreaPrediction:
      type: object
      additionalProperties: false
      required: [area, name, model, exists, weight, n_samples]
      properties:
        area: { type: integer, minimum: 1, maximum: 5 }
        name: { enum: [left_behind, left_ahead, right_behind, right_ahead, keep] }
        model: { enum: [yield, pass, keep] }
        exists: { type: boolean }
        reason: { type: string, description: 'Why a masked area does not exist.' }
        weight: { type: number, minimum: 0, maximum: 1 }
        n_samples: { type: integer, minimum: 0 }
        reference: { $ref: '#/components/schemas/Reference' }
        ttlc: { $ref: '#/components/schemas/Distribution1' }
        destination: { $ref: '#/components/schemas/Distribution1' }
        gmm: { type: array, items: { $ref: '#/components/schemas/Component2' } }
        redraws: { $ref: '#/components/schemas/Redraws' }
        summary: { $ref: '#/components/schemas/StepSummary' }
        samples: { type: array, items: { $ref: '#/components/schemas/Sample' } }
        overridden:
          type: array
          items: { enum: [weight, model, ttlc] }
          description: 'What a what-if changed here; with `model`, the `model` field is the forced one.'
        conditioned_on_plan: { type: boolean, description: 'In a plan''s set: the ego takes part in this area, so its samples follow the plan (absent: they are the samples without a plan).' }
    TargetPrediction:
      type: object
      additionalProperties: false
      required: [id, lane, areas, redraws, out_of_distribution]
      properties:
        id: { type: integer }
        lane: { type: integer, minimum: 1 }
        areas: { type: array, minItems: 5, maxItems: 5, items: { $ref: '#/components/schemas/AreaPrediction' } }
        redraws: { $ref: '#/components/schemas/Redraws' }
        out_of_distribution:
          type: array
          description: 'SIMP inputs far outside the training data (past the manifest''s training range by more than 10 % of its width): trust this prediction less. Empty when none are, or when the models record no training ranges.'
          items: { $ref: '#/components/schemas/OutOfRange' }
        calibration_strength:
          type: number
          minimum: 0
          maximum: 1
          description: 'How much of the real-road calibration of SIMP''s weights applies to this target: 1 at the speeds it was fitted on, 0 beyond them (the weights are then the network''s own, trained on simulation), between in the fade. Absent when the models carry no calibration.'
        spread_calibration_strength:
          type: number
          minimum: 0
          maximum: 1
          description: 'How much of the real-road calibration of the samples'' spread applies to this target (1: in full): each area''s samples of the predicted vehicle are spread around their mean and moved as a whole by a fitted, horizon-dependent width, their reference moving along the road with them (docs/spread-calibration.md); areas whose model or T a what-if fixes, and areas that follow an ego plan, are as drawn. Absent when the models carry none.'
        state:
          type: object
          additionalProperties: false
          required: [x, y, speed, lateral_velocity, acceleration]
          description: 'The state the prediction starts from, when the tracker estimated it from the target''s history.'
          properties:
            x: { type: number }
            y: { type: number }
            speed: { type: number }
            lateral_velocity: { type: number }
            acceleration: { type: number }
    PlanPrediction:
      type: object
      additionalProperties: false
      required: [ego, predictions]
      properties:
        name: { type: string }
        ego: { $ref: '#/components/schemas/Track' }
        predictions: { type: array, items: { $ref: '#/components/schemas/TargetPrediction' }, description: 'One per target, in request order.' }
    OutOfRange:
      type: object
      additionalProperties: false
      required: [feature, value, training_range]
      properties:
        feature: { type: string, description: 'SIMP feature name (GET /model lists them).' }
        value: { type: number }
        training_range: { type: array, minItems: 2, maxItems: 2, items: { type: number } }
    PredictResponse:
      type: object
      additionalProperties: false
      required: [model_version, schema_version, seed, dt, horizon, samples, predictions, redraws, compute_ms]
      properties:
        model_version: { type: string }
        schema_version: { type: integer }
        seed: { type: integer }
        dt: { type: number }
        horizon: { type: number }
        samples: { type: integer }
        predictions: { type: array, items: { $ref: '#/components/schemas/TargetPrediction' }, description: 'One per target, in request order: the predictions without a plan.' }
        plans: { type: array, items: { $ref: '#/components/schemas/PlanPrediction' }, description: 'With `ego` in the request: one prediction set per plan, in plan order.' }
        redraws: { $ref: '#/components/schemas/Redraws' }
        compute_ms: { type: number }
    ModelInfo:
      type: object
      additionalProperties: false
      required: [model_version, trained, schema_version, feature_names, n_components, decoders, manifest, limits]
      properties:
        model_version: { type: string }
        trained: { type: boolean, description: 'False for the untrained shape-only models of `scenecast synth-models`.' }
        schema_version: { type: integer }
        feature_names: { type: array, items: { type: string } }
        n_components: { type: integer }
        decoders: { type: array, items: { enum: [yield, pass, keep, pass_notime] } }
        manifest: { type: object, description: 'models/manifest.json as loaded.' }
        limits:
          type: object
          additionalProperties: false
          required: [max_body_bytes, max_vehicles, max_lanes, max_targets, max_samples, max_horizon, max_request_rows, max_response_bytes, max_plans, compute_budget_rows, max_concurrent, deadline_ms, body_timeout_ms, header_timeout_ms]
          properties:
            max_body_bytes: { type: integer }
            max_vehicles: { type: integer }
            max_lanes: { type: integer }
            max_targets: { type: integer }
            max_samples: { type: integer }
            max_horizon: { type: number }
            max_request_rows: { type: integer, description: 'Most decoder rows a request may cost in the worst case: (targets + plans x targets with the ego among their neighbours) x samples x horizon steps x 2 x (1 + max_sample_redraws) x (1 + max_step_redraws); more is 422.' }
            max_response_bytes: { type: integer, description: 'Largest response a request may ask for (estimated at admission from the output options); more is 422.' }
            max_plans: { type: integer, description: 'Most candidate plans of the ego per request.' }
            compute_budget_rows: { type: integer, description: 'Decoder rows without redraws ((targets + plans x targets with the ego among their neighbours) x samples x steps) all admitted requests may hold at once; a request that does not fit now gets 503 over_budget.' }
            max_concurrent: { type: integer }
            deadline_ms: { type: integer }
            body_timeout_ms: { type: integer }
            header_timeout_ms: { type: integer }
