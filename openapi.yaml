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
        scenecast_connection_errors_total{kind=header_timeout|headers_too_large|bad_request|incomplete|io|accept}
        (protocol-level refusals such as 431 and 400 that never reach a route),
        scenecast_connections_open, scenecast_out_of_distribution_targets_total and
        scenecast_out_of_distribution_inputs_total{feature}. Redraw rate per motion model =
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
          description: The OpenAPI description.
          content:
            application/yaml:
              schema: { type: string }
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
                     deadline_exceeded, cancelled, not_ready, model, inference, io]
            message: { type: string }
            field:
              type: string
              description: JSON path of the offending field, e.g. `scene.vehicles[2].x`.
    Vehicle:
      type: object
      additionalProperties: false
      required: [id, x, y, speed]
      properties:
        id: { type: integer, minimum: 0, description: 'Unique within the scene.' }
        x: { type: number, description: 'Lateral centre (m); within 1 m of the road.' }
        y: { type: number, description: 'Longitudinal front position (m), |y| <= 1e6.' }
        speed: { type: number, minimum: -0.5, maximum: 90, description: 'm/s; down to -0.5 (tracker noise on a stopped vehicle) is taken as 0.' }
        lateral_velocity: { type: number, default: 0, minimum: -10, maximum: 10 }
        acceleration: { type: number, default: 0, minimum: -20, maximum: 20 }
        length: { type: number, default: 4.5, minimum: 0.5, maximum: 40 }
        width: { type: number, default: 1.8, minimum: 0.3, maximum: 5 }
        lane: { type: [integer, 'null'], minimum: 1, description: 'Derived from x when absent. When given, x must lie within the lane or at most 1 m outside its markings (a lane change straddles the marking); otherwise 422.' }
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
    Redraws:
      type: object
      additionalProperties: false
      required: [ttlc, ttlc_clamped, step, step_clamped, overlap, final_state, exhausted, decoder_calls]
      properties:
        ttlc: { type: integer, description: 'TTLC draws outside [dt, max_ttlc] redrawn.' }
        ttlc_clamped: { type: integer }
        step: { type: integer, description: 'Infeasible actions redrawn.' }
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
        predictions: { type: array, items: { $ref: '#/components/schemas/TargetPrediction' } }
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
          required: [max_body_bytes, max_vehicles, max_lanes, max_targets, max_samples, max_horizon, max_request_rows, max_response_bytes, compute_budget_rows, max_concurrent, deadline_ms, body_timeout_ms, header_timeout_ms]
          properties:
            max_body_bytes: { type: integer }
            max_vehicles: { type: integer }
            max_lanes: { type: integer }
            max_targets: { type: integer }
            max_samples: { type: integer }
            max_horizon: { type: number }
            max_request_rows: { type: integer, description: 'Most decoder rows a request may cost in the worst case: targets x samples x horizon steps x 2 x (1 + max_sample_redraws) x (1 + max_step_redraws); more is 422.' }
            max_response_bytes: { type: integer, description: 'Largest response a request may ask for (estimated at admission from the output options); more is 422.' }
            compute_budget_rows: { type: integer, description: 'Decoder rows without redraws (targets x samples x steps) all admitted requests may hold at once; a request that does not fit now gets 503 over_budget.' }
            max_concurrent: { type: integer }
            deadline_ms: { type: integer }
            body_timeout_ms: { type: integer }
            header_timeout_ms: { type: integer }
