// @ts-check
// The API's payloads as JSDoc types, from the OpenAPI document (/api/v1/openapi.json)
// and the Rust types it is generated from. Enumerations hold exactly the values the
// server sends (src/store/types.rs); ids are numbers. Only types, no code: modules
// import them with `@typedef {import("./types.js").Name} Name`.

/** @typedef {"viewer" | "operator" | "admin"} Role */
/** @typedef {{name: string, role: Role}} WhoAmI */

/** @typedef {"created" | "running" | "paused" | "done" | "aborted" | "failed"} SessionState */
/** @typedef {"queued" | "running" | "done" | "failed" | "cancelled"} SolveStatus */
/** @typedef {"passed" | "failed" | "error"} ValidationStatus */
/** @typedef {"ok" | "drift" | "failed" | "skipped"} Verdict */
/** @typedef {"none" | "pending" | "delivered" | "failed"} WebhookStatus */
/** @typedef {"train" | "test"} Split */
/** A calibration's model check (`ModelVerdict` in the document). @typedef {"good" | "check" | "poor"} ModelVerdict */

/** Row-major 4x4 transform, metres. @typedef {number[][]} Matrix4 */

/** The body of every error answer. @typedef {{error: string, message: string, detail: object}} ErrorBody */

/**
 * A Rust enum with a catch-all variant, as serde writes it: the variant's name, or
 * `{"Other": "the controller's own name"}`.
 * @typedef {string | {Other: string}} OpenEnum
 */

/**
 * @typedef {object} RobotStatus
 * @property {OpenEnum} mode
 * @property {OpenEnum} safety
 * @property {boolean} program_running
 * @property {boolean | null} [remote_control]
 * @property {string | null} [error] Last error or warning of the controller.
 */

/**
 * @typedef {object} CameraInfo
 * @property {number} width
 * @property {number} height
 * @property {"Gray8" | "Rgb8" | "Yuyv" | "Mjpeg"} format
 * @property {boolean} has_depth
 */

/**
 * Noise levels of a solve (`NoiseReport`).
 * @typedef {object} NoiseReport
 * @property {number} pixel_px Corner noise, px per image axis.
 * @property {number | null} [robot_mm] The arm's pose error per capture, mm per axis; null: poses taken as exact.
 * @property {number | null} [robot_deg] Its rotation part, degrees per axis.
 * @property {boolean} estimated Whether the robot's levels were estimated from the data (else configured).
 */

/**
 * @typedef {object} CalibrationSummary
 * @property {number} id
 * @property {string} robot
 * @property {number} version Per robot.
 * @property {boolean} active
 * @property {string} method
 * @property {number} rms_px Training RMS.
 * @property {number | null} [session]
 * @property {number | null} [solve]
 * @property {number} created_at_ms
 * @property {number | null} [activated_at_ms]
 * @property {ModelVerdict | null} [verdict] Null: stored before the model check, or a method without it.
 * @property {NoiseReport | null} [noise] Null: stored before noise levels were reported, or a method without them.
 */

/**
 * `GET /cell`.
 * @typedef {object} CellStatus
 * @property {string} robot Robot model name.
 * @property {boolean} simulated
 * @property {{Ok: RobotStatus} | {Err: string}} robot_status
 * @property {number[] | null} [joints]
 * @property {CameraInfo} camera
 * @property {number | null} [placements] Board placements the cell offers.
 * @property {number | null} [motion_owner] Session holding the arm.
 * @property {CalibrationSummary | null} [active_calibration]
 */

/** @typedef {{cols: number, rows: number, square_mm: number}} BoardSpec */

/**
 * A session's capture plan (its stored `parameters`).
 * @typedef {object} SessionPlan
 * @property {number} placements
 * @property {number} poses_per_placement
 * @property {number} test_poses
 * @property {number} [seed]
 * @property {boolean} [confirm_placements]
 */

/** @typedef {{key: string, reason: string}} SkippedPose */

/**
 * Progress of a capture session (also the data of a `session` event).
 * @typedef {object} SessionProgress
 * @property {number} session
 * @property {SessionState} state As last seen by the runner.
 * @property {number} captured
 * @property {number} total
 * @property {SkippedPose[]} skipped
 * @property {string | null} [current] Key being worked on (`p{placement}-{index}`).
 * @property {number | null} [last_capture]
 * @property {string | null} [message]
 * @property {number | null} [awaiting_placement] Waiting for the technician to confirm.
 */

/**
 * `GET /sessions/{id}`: the stored session with its runner's progress.
 * @typedef {object} SessionView
 * @property {number} id
 * @property {string} name
 * @property {string} robot
 * @property {BoardSpec} board
 * @property {{width: number, height: number}} camera
 * @property {SessionState} state
 * @property {SessionPlan} parameters
 * @property {number} created_at_ms
 * @property {number} updated_at_ms
 * @property {SessionProgress | null} [progress]
 */

/** A session of `GET /sessions` (no progress). @typedef {Omit<SessionView, "progress">} Session */

/** @typedef {{found: boolean, corners?: number[][] | null}} Detection */

/**
 * `GET /sessions/{id}/captures`.
 * @typedef {object} CaptureView
 * @property {number} id
 * @property {number} session
 * @property {string} key
 * @property {number} seq
 * @property {number} placement
 * @property {Split} split
 * @property {number} captured_at_ms
 * @property {Detection | null} [detection]
 * @property {string} image_url
 */

/**
 * Progress of a solve (also the data of a `solve` event).
 * @typedef {object} SolveProgress
 * @property {number} solve
 * @property {SolveStatus} status
 * @property {number | null} [iteration]
 * @property {number | null} [cost]
 * @property {number | null} [calibration] Stored from it, when done.
 * @property {string | null} [error]
 */

/**
 * `POST /solves`, and the stored part of `GET /solves/{id}`.
 * @typedef {object} Solve
 * @property {number} id
 * @property {number} session
 * @property {string} method
 * @property {SolveStatus} status
 * @property {string | null} [error]
 */

/** `GET /solves/{id}`. @typedef {Solve & {progress?: SolveProgress | null, calibration_id?: number | null}} SolveView */

/**
 * One kinematic parameter in display units.
 * @typedef {object} ParameterRow
 * @property {string} name `joint3.d`, ...
 * @property {string} unit `mm` or `deg`.
 * @property {number} nominal
 * @property {number} calibrated
 * @property {number} delta
 * @property {number | null} [std]
 * @property {string | null} [fixed] Why it was held fixed.
 */

/**
 * One capture's residuals under a solution (the calibration report's `per_image`).
 * @typedef {object} PerImage
 * @property {string} id
 * @property {number} placement
 * @property {Split} split
 * @property {number} rms_px
 * @property {number} [max_px]
 * @property {number[]} residuals_px |r| per corner.
 * @property {Matrix4 | null} [t_base_cam]
 */

/**
 * A training capture whose robot pose stands out.
 * @typedef {object} PoseOutlier
 * @property {string} capture Capture id (`p{placement}-{index}`).
 * @property {number} mm Size of its estimated pose error, mm.
 * @property {number} deg Rotation part, degrees.
 * @property {number} statistic
 * @property {number} p_value Family-wise.
 * @property {boolean} left_out Whether the solve left it out.
 */

/**
 * The model check of a solve (`calibration.json`'s `model_check`).
 * @typedef {object} ModelCheck
 * @property {ModelVerdict} verdict
 * @property {string[]} reasons In words for the technician.
 * @property {{captures: number, dof: number, ratio: number, p_value: number} | null} [held_out]
 * @property {PoseOutlier[]} pose_outliers
 */

/**
 * `calibration.json` (the parts the dashboard shows).
 * @typedef {object} Calibration
 * @property {string} robot
 * @property {string} method
 * @property {Matrix4} hand_eye `t_ee_cam`.
 * @property {Record<string, number>} intrinsics fx, fy, cx, cy, k1, k2, p1, p2, k3.
 * @property {Matrix4[]} boards `t_base_board` per placement.
 * @property {{name: string, reason: string}[]} fixed
 * @property {Record<string, number>} std Per free parameter (m, rad, px).
 * @property {{rms_px: number, outliers: number}} residuals
 * @property {{per_image?: PerImage[], predicted_point_in_camera_rms_mm?: number | null}} [report]
 * @property {NoiseReport} [noise] Absent in files written before it.
 * @property {ModelCheck} [model_check] Absent in files written before it.
 */

/** `GET /calibrations/{id}`. @typedef {CalibrationSummary & {parameters: ParameterRow[], calibration: Calibration}} CalibrationDetail */

/**
 * Offsets of the tool centre from the board's normal line and target point.
 * @typedef {{from_normal_mm?: number, from_target_mm?: number, height_mm?: number}} ApproachOffsets
 */

/**
 * A validation's measured values (`result` of the API, `metrics` of the store).
 * @typedef {object} ValidationResult
 * @property {number} [standoff_mm]
 * @property {number} [pass_mm]
 * @property {number} [placement]
 * @property {ApproachOffsets & {corners_used?: number}} [camera] What the camera measured.
 * @property {ApproachOffsets} [truth] The simulated cell's ground truth.
 * @property {string} [error]
 */

/**
 * `GET /validations`, `POST /validations`.
 * @typedef {object} ValidationView
 * @property {number} id
 * @property {number} calibration_id
 * @property {ValidationStatus} status
 * @property {ValidationResult} result
 * @property {number} created_at_ms
 */

/**
 * A schedule's latest run, short.
 * @typedef {object} RunSummary
 * @property {number} id
 * @property {number} at_ms Started.
 * @property {number | null} [finished_at_ms] Null while running.
 * @property {Verdict | null} [verdict] Null while running.
 * @property {number | null} [drift_mm]
 * @property {number | null} [drift_max_mm]
 * @property {string | null} [message]
 * @property {WebhookStatus} webhook_status
 */

/**
 * `GET /schedules`.
 * @typedef {object} ScheduleView
 * @property {number} id
 * @property {string} name
 * @property {string} cron UTC.
 * @property {boolean} enabled
 * @property {string} method
 * @property {number} placements
 * @property {number} poses_per_placement
 * @property {number} test_poses
 * @property {boolean} auto_activate
 * @property {number | null} [next_run_at_ms]
 * @property {boolean} running
 * @property {RunSummary | null} [last_run]
 * @property {number} created_at_ms
 * @property {number} updated_at_ms
 */

/** `POST /robot/stop`. @typedef {{stopped: boolean, paused_session?: number | null}} RobotStopped */

// The data of the event stream's events (`GET /events`): a ServiceEvent, tagged by `type`.

/** Event `session`. @typedef {SessionProgress & {type: "session"}} SessionEvent */
/** Event `solve`. @typedef {SolveProgress & {type: "solve"}} SolveEvent */
/**
 * Event `validation`: the stored record (`metrics` is the API's `result`).
 * @typedef {object} ValidationEvent
 * @property {"validation"} type
 * @property {number} id
 * @property {number} calibration
 * @property {ValidationStatus} status
 * @property {ValidationResult} metrics
 * @property {number} created_at_ms
 */
/** Event `robot`: the arm was stopped through the API. @typedef {{type: "robot_stopped", paused_session?: number | null}} RobotEvent */
/**
 * Event `schedule`: a scheduled run finished (again when its webhook delivery ended).
 * @typedef {object} ScheduleEvent
 * @property {"schedule_run"} type
 * @property {number} id
 * @property {number} schedule_id
 * @property {string} schedule_name
 * @property {Verdict | null} [verdict]
 * @property {string | null} [reason]
 * @property {number} started_at_ms
 * @property {number | null} [finished_at_ms]
 */

export {};
