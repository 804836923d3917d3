//! The OpenAPI 3.1 document of the daemon, generated from the code with
//! [utoipa](https://docs.rs/utoipa) and served at `GET /api/v1/openapi.json`.
//!
//! Why utoipa: it is the widely used OpenAPI generator with an axum integration; the document comes from
//! the handlers' `#[utoipa::path]` annotations and the `ToSchema` derives of the very
//! types the handlers take and return, so a changed request or response type changes
//! the document with it. Routes are registered through utoipa-axum's `OpenApiRouter`
//! with `routes!(handler, ...)` (each resource file's `router()`, assembled by
//! [`super::routes`]), which takes the method and path
//! from the annotation: a route under `/api/v1` cannot exist without its documentation.
//! Roles are checked by the handlers' extractors ([`super::auth`]), so the router needs
//! no role middleware that utoipa would have to know about.
//!
//! How to add a route:
//! 1. Write the handler with the role extractor it needs (`Viewer`, `Operator`,
//!    `Admin`, or none for a public route) and typed input and output (`ApiJson<T>`,
//!    `ApiPath<i64>`, `ApiQuery<Q>`, `Json<R>`), deriving `utoipa::ToSchema` on `T`
//!    and `R`.
//! 2. Annotate it: `#[utoipa::path(get, path = "/things/{id}", tag = "things",
//!    params(("id" = i64, Path, description = "...")), security(("bearer" =
//!    ["viewer"])), responses((status = 200, body = Thing), (status = 404, body =
//!    ErrorBody)))`. The doc comment is the summary (first line) and description.
//!    The one scope of the `bearer` requirement is the route's least role; leave
//!    `security` out for a public route.
//!    A new tag also goes into [`ApiDoc`]'s `tags`; give an `operation_id` when the
//!    function name is not unique across the API (the tests check both).
//! 3. Register it with `.routes(routes!(handler))` in its resource file's `router()`
//!    (a new resource is a new file whose `router()` is merged in [`super::routes`]).
//!    Handlers call one service method and format its answer; errors are
//!    [`ApiError`](super::ApiError)s with an [`ErrorCode`] (a new code is a new variant,
//!    and the `Error` schema lists them all).
//!
//! [`Roles`] then writes each operation's least role as the `x-armcal-role` extension
//! (`none` for public routes; the auth-matrix test and the API docs read it), states it
//! in the description, and adds the 401/403/429 answers of the token check. The tests
//! check the document against the official OpenAPI 3.1 schema, check that every `$ref`
//! resolves, and run every route of the document with every role. A daemon without
//! auth serves [`document_without_auth`] ([`WithoutAuth`]: no token requirements).

use super::error::{ErrorBody, ErrorCode};
use std::sync::LazyLock;
use utoipa::Modify;
use utoipa::openapi::security::{Http, HttpAuthScheme, SecurityScheme};
use utoipa::openapi::{Content, OpenApi, Ref, RefOr, Response};

/// Name of the bearer-token security scheme.
pub const BEARER: &str = "bearer";

/// Name of the operation extension that carries a route's least role.
pub const ROLE_EXTENSION: &str = "x-armcal-role";

/// What a public route has as its [`ROLE_EXTENSION`].
pub const PUBLIC: &str = "none";

/// The static part of the document: info (title and version from Cargo), tags, the
/// bearer scheme; the paths come from the routers.
#[derive(utoipa::OpenApi)]
#[openapi(
    info(
        title = "armcal",
        description = "Robot arm and wrist camera joint calibration daemon. Every route under /api/v1 \
                       but health and this document needs a bearer token whose role is at least the \
                       operation's `x-armcal-role` (viewer < operator < admin). Errors are JSON \
                       `{\"error\", \"message\", \"detail\"}` (the `Error` schema)."
    ),
    modifiers(&Security),
    // RobotStatus is referenced only from the hand-written robot_status schema, and
    // SessionAction only from a path parameter (utoipa collects neither by itself).
    components(schemas(
        ErrorBody,
        ErrorCode,
        crate::hardware::RobotStatus,
        crate::service::SessionAction
    )),
    tags(
        (name = "meta", description = "Health, this document, the caller, metrics"),
        (name = "cell", description = "Robot, camera and the arm's stop"),
        (name = "sessions", description = "Capture sessions and their captures"),
        (name = "solves", description = "Solving a session into a calibration"),
        (name = "calibrations", description = "Stored calibrations: activate, export, compare, roll back"),
        (name = "validations", description = "The approach validation move"),
        (name = "kinematics", description = "Forward and inverse kinematics under the active calibration"),
        (name = "schedules", description = "Scheduled re-calibration"),
        (name = "tokens", description = "Bearer tokens: list, create, revoke (admin)"),
        (name = "events", description = "Server-sent events"),
    )
)]
pub(super) struct ApiDoc;

/// Adds the bearer security scheme.
struct Security;

impl Modify for Security {
    fn modify(&self, openapi: &mut OpenApi) {
        let components = openapi.components.get_or_insert_with(Default::default);
        let mut http = Http::new(HttpAuthScheme::Bearer);
        http.description = Some(
            "An API token (`armcal serve` prints an admin token at first start). The scope \
             of an operation's requirement is its least role."
                .into(),
        );
        components.add_security_scheme(BEARER, SecurityScheme::Http(http));
    }
}

/// Writes every operation's least role as [`ROLE_EXTENSION`] and into its description,
/// adds the token check's error answers to the operations that need a token, and gives
/// answers declared without a description their status's reason phrase.
pub struct Roles;

/// The least role an operation's security requirements name: the scope of its
/// [`BEARER`] requirement, or [`PUBLIC`] without one.
fn least_role(op: &utoipa::openapi::path::Operation) -> String {
    let scopes = op.security.iter().flatten().find_map(|req| {
        let v = serde_json::to_value(req).ok()?;
        let scopes = v.get(BEARER)?.as_array()?.clone();
        Some(scopes)
    });
    match scopes.as_deref() {
        Some([role]) => role.as_str().unwrap_or(PUBLIC).to_string(),
        // No scope or several: not one of our roles; the tests reject it.
        Some(other) => format!("invalid: {other:?}"),
        None => PUBLIC.to_string(),
    }
}

fn error_response(description: &str) -> RefOr<Response> {
    let mut r = Response::new(description);
    r.content.insert(
        "application/json".into(),
        RefOr::T(Content::new(Some(Ref::from_schema_name("Error")))),
    );
    RefOr::T(r)
}

/// Every operation of the document (the methods the API uses).
fn operations_mut(
    openapi: &mut OpenApi,
) -> impl Iterator<Item = &mut utoipa::openapi::path::Operation> {
    openapi.paths.paths.values_mut().flat_map(|item| {
        [
            &mut item.get,
            &mut item.put,
            &mut item.post,
            &mut item.delete,
            &mut item.patch,
        ]
        .into_iter()
        .flatten()
    })
}

impl Modify for Roles {
    fn modify(&self, openapi: &mut OpenApi) {
        for op in operations_mut(openapi) {
            for (status, r) in op.responses.responses.iter_mut() {
                if let RefOr::T(r) = r
                    && r.description.is_empty()
                {
                    // OpenAPI requires one; the reason phrase says enough.
                    r.description = status
                        .parse::<u16>()
                        .ok()
                        .and_then(|s| axum::http::StatusCode::from_u16(s).ok())
                        .and_then(|s| s.canonical_reason())
                        .unwrap_or("Answer")
                        .to_string();
                }
            }
            let role = least_role(op);
            let needs = if role == PUBLIC {
                "Public: no token needed.".to_string()
            } else {
                format!("Least role: `{role}`.")
            };
            op.description = Some(match op.description.take() {
                Some(d) if !d.is_empty() => format!("{d}\n\n{needs}"),
                _ => needs,
            });
            op.extensions.get_or_insert_with(Default::default).insert(
                ROLE_EXTENSION.into(),
                serde_json::Value::String(role.clone()),
            );
            if role != PUBLIC {
                let responses = &mut op.responses.responses;
                for (status, text) in [
                    ("401", "No bearer token, or an unknown or revoked one"),
                    ("403", "The token's role is below the least role"),
                    ("429", "Too many failed token checks from this address"),
                ] {
                    responses
                        .entry(status.into())
                        .or_insert_with(|| error_response(text));
                }
            }
        }
    }
}

/// Adds the error answers that come from the shared extractors and the store rather
/// than from a handler, to every operation they apply to (unless it documents them
/// itself): a JSON body's 413/415/422, a path id's 404 (no such record) and 422, a
/// query's 400, and a write's 409 (the store refuses a constraint violation or a state
/// change), 503 (database locked by another program) and 507 (data disk full).
pub struct CommonErrors;

impl Modify for CommonErrors {
    fn modify(&self, openapi: &mut OpenApi) {
        use utoipa::openapi::path::ParameterIn;
        for item in openapi.paths.paths.values_mut() {
            for (writes, op) in [
                (false, &mut item.get),
                (true, &mut item.put),
                (true, &mut item.post),
                (true, &mut item.delete),
                (true, &mut item.patch),
            ] {
                let Some(op) = op else { continue };
                let params = op.parameters.as_deref().unwrap_or_default();
                let has = |place: ParameterIn| {
                    params
                        .iter()
                        .any(|p| matches!(p, RefOr::T(p) if p.parameter_in == place))
                };
                let too_large = format!(
                    "The body is larger than the limit ({} KiB)",
                    super::MAX_BODY_BYTES / 1024
                );
                let mut add: Vec<(&str, &str)> = Vec::new();
                if op.request_body.is_some() {
                    add.extend([
                        ("413", too_large.as_str()),
                        ("415", "The body is not sent as `Content-Type: application/json`"),
                        (
                            "422",
                            "The body is not JSON of the documented shape, or a value in it is out of range",
                        ),
                    ]);
                }
                if has(ParameterIn::Path) {
                    add.extend([
                        ("404", "No record has this id"),
                        ("422", "A path id is not an integer"),
                    ]);
                }
                if has(ParameterIn::Query) {
                    add.push(("400", "A query parameter is unknown or out of range"));
                }
                if writes {
                    add.extend([
                        (
                            "409",
                            "The change conflicts with what is stored (a name in use, a record \
                             that others refer to) or with the state it is in",
                        ),
                        (
                            "503",
                            "The database is locked by another program (`store_busy`): retry",
                        ),
                        (
                            "507",
                            "The data disk is full (`storage_full`): nothing was stored",
                        ),
                    ]);
                }
                for (status, text) in add {
                    op.responses
                        .responses
                        .entry(status.into())
                        .or_insert_with(|| error_response(text));
                }
            }
        }
    }
}

/// Takes the token out of the document of a daemon that checks none (`--no-auth`):
/// no operation has a security requirement or the token check's 401/403/429 answers,
/// and the info says so. Each keeps its [`ROLE_EXTENSION`], the role it needs where
/// tokens are checked.
pub struct WithoutAuth;

impl Modify for WithoutAuth {
    fn modify(&self, openapi: &mut OpenApi) {
        if let Some(d) = openapi.info.description.as_mut() {
            d.push_str(
                " This daemon runs without auth (`armcal serve --no-auth`, simulated cells \
                 only): no token is checked and every caller has the admin role.",
            );
        }
        for op in operations_mut(openapi) {
            op.security = None;
            for status in ["401", "403", "429"] {
                op.responses.responses.remove(status);
            }
        }
    }
}

/// The document, built once from the routers that serve the routes, with [`Roles`]
/// and [`CommonErrors`] applied.
pub fn document() -> &'static OpenApi {
    static DOC: LazyLock<OpenApi> = LazyLock::new(|| {
        let mut doc = super::documented_router().into_openapi();
        Roles.modify(&mut doc);
        CommonErrors.modify(&mut doc);
        doc
    });
    &DOC
}

/// [`document`] as a daemon without auth serves it ([`WithoutAuth`] applied).
pub fn document_without_auth() -> &'static OpenApi {
    static DOC: LazyLock<OpenApi> = LazyLock::new(|| {
        let mut doc = document().clone();
        WithoutAuth.modify(&mut doc);
        doc
    });
    &DOC
}
