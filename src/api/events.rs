//! `GET /api/v1/events` (viewer): server-sent events. Each event's name is its kind
//! ([`ServiceEvent::kind`]) and its data one [`ServiceEvent`] as JSON; the stream ends
//! when the server shuts down. `EventSource` cannot send headers, so the token may also
//! be given as `?access_token=` ([`super::auth`]).
//!
//! The document describes one event of the stream as OpenAPI 3.2 and schemathesis read
//! a `text/event-stream` schema: an object with `event` (the name) and `data` (a string
//! of JSON, `contentSchema` the payload that goes with that name), [`ServerSentEvent`].

use super::AppState;
use super::auth::Viewer;
use crate::service::ServiceEvent;
use axum::extract::State;
use axum::response::sse::{Event, KeepAlive, Sse};
use futures::StreamExt;
use std::convert::Infallible;
use utoipa::openapi::schema::{AllOfBuilder, ObjectBuilder, OneOfBuilder, Schema, Type};
use utoipa::openapi::{Ref, RefOr};
use utoipa::{PartialSchema, ToSchema};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// The routes, to be merged into `/api/v1`'s router.
pub(super) fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(events))
}

/// One event of the stream, as a client's SSE parser sees it (the schema of the
/// `text/event-stream` answer; never built, the handler writes axum's events).
pub(super) struct ServerSentEvent;

/// `{"type": "string", "enum": [value]}`.
fn one_string(value: &str) -> ObjectBuilder {
    ObjectBuilder::new()
        .schema_type(Type::String)
        .enum_values(Some([value]))
}

impl PartialSchema for ServerSentEvent {
    fn schema() -> RefOr<Schema> {
        let names: Vec<&str> = ServiceEvent::KINDS.iter().map(|(n, _)| *n).collect();
        let mut kinds = OneOfBuilder::new();
        for (name, tag) in ServiceEvent::KINDS {
            // The payload of this event name: a ServiceEvent with this `type`.
            let payload = AllOfBuilder::new()
                .item(Ref::from_schema_name(ServiceEvent::name()))
                .item(
                    ObjectBuilder::new()
                        .property("type", one_string(tag))
                        .required("type"),
                );
            kinds = kinds.item(
                ObjectBuilder::new()
                    .property("event", one_string(name))
                    .property(
                        "data",
                        ObjectBuilder::new()
                            .schema_type(Type::String)
                            .content_media_type("application/json")
                            .content_schema(Some(payload)),
                    ),
            );
        }
        let fields = ObjectBuilder::new()
            .property(
                "event",
                ObjectBuilder::new()
                    .schema_type(Type::String)
                    .enum_values(Some(names)),
            )
            .required("event")
            .property(
                "data",
                ObjectBuilder::new()
                    .schema_type(Type::String)
                    .content_media_type("application/json"),
            )
            .required("data")
            .property("id", ObjectBuilder::new().schema_type(Type::String))
            .property("retry", ObjectBuilder::new().schema_type(Type::Integer));
        AllOfBuilder::new()
            .description(Some(
                "One server-sent event: `event` is its kind and `data` one ServiceEvent as \
                 JSON, whose `type` goes with the kind (robot: robot_stopped, schedule: \
                 schedule_run). Keep-alive comments carry no event.",
            ))
            .item(fields)
            .item(kinds)
            .into()
    }
}

impl ToSchema for ServerSentEvent {
    fn schemas(schemas: &mut Vec<(String, RefOr<Schema>)>) {
        schemas.push((ServiceEvent::name().into(), ServiceEvent::schema()));
        <ServiceEvent as ToSchema>::schemas(schemas);
    }
}

/// Server-sent events: session, solve, validation, robot, schedule
///
/// Each event's name is its kind and its data one `ServiceEvent` as JSON of the `type`
/// that goes with the kind. `EventSource` cannot send headers, so the token may also be
/// given as `?access_token=`.
#[utoipa::path(
    get,
    path = "/events",
    tag = "events",
    params(("access_token" = Option<String>, Query, description = "The bearer token, for clients that cannot send headers")),
    security(("bearer" = ["viewer"])),
    responses((status = 200, description = "An endless `text/event-stream`; each event is a ServerSentEvent", body = ServerSentEvent, content_type = "text/event-stream"))
)]
async fn events(
    _: Viewer,
    State(st): State<AppState>,
) -> Sse<impl futures::Stream<Item = Result<Event, Infallible>>> {
    let rx = st.service.subscribe();
    let stream = tokio_stream::wrappers::BroadcastStream::new(rx)
        .filter_map(|item| async move {
            // A lagging client misses events; it can re-read the resources.
            let ev: ServiceEvent = item.ok()?;
            Event::default()
                .event(ev.kind())
                .json_data(&ev)
                .ok()
                .map(Ok)
        })
        .take_until(st.shutdown_signal());
    Sse::new(stream).keep_alive(KeepAlive::default())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::{Value, json};

    /// A validator of `schema` whose `$ref`s resolve in the document's components.
    fn validator(doc: &Value, schema: &Value) -> jsonschema::Validator {
        let mut root = schema.clone();
        root["components"] = doc["components"].clone();
        jsonschema::validator_for(&root).expect("the schema compiles")
    }

    /// What a client (and schemathesis) checks of one event: the event object against
    /// `ServerSentEvent`, then its data against the `contentSchema` of its name's branch.
    fn check(doc: &Value, event: &str, data: &str) -> Result<(), String> {
        let sse = json!({"$ref": "#/components/schemas/ServerSentEvent"});
        let object = json!({"event": event, "data": data});
        validator(doc, &sse)
            .validate(&object)
            .map_err(|e| format!("event object: {e}"))?;
        let branches = doc["components"]["schemas"]["ServerSentEvent"]["allOf"][1]["oneOf"]
            .as_array()
            .expect("one branch per kind");
        let mut mine = branches
            .iter()
            .filter(|b| b["properties"]["event"]["enum"] == json!([event]));
        let branch = mine.next().ok_or(format!("no branch for {event}"))?;
        assert!(mine.next().is_none(), "two branches for {event}");
        let content = &branch["properties"]["data"]["contentSchema"];
        let parsed: Value = serde_json::from_str(data).map_err(|e| e.to_string())?;
        validator(doc, content)
            .validate(&parsed)
            .map_err(|e| format!("data of {event}: {e}"))
    }

    /// Every kind of event, as the stream writes it, matches the document; a payload
    /// under another kind's name does not.
    #[test]
    fn every_event_kind_matches_its_documented_schema() {
        let doc = serde_json::to_value(super::super::openapi::document()).unwrap();
        let samples = ServiceEvent::samples();
        for ev in &samples {
            let data = serde_json::to_string(ev).unwrap();
            check(&doc, ev.kind(), &data).unwrap_or_else(|e| panic!("{e}: {data}"));
        }
        let session = serde_json::to_string(&samples[0]).unwrap();
        assert!(check(&doc, "validation", &session).is_err());
        assert!(check(&doc, "message", &session).is_err());
        let events = &doc["paths"]["/api/v1/events"]["get"]["responses"]["200"]["content"];
        assert_eq!(
            events["text/event-stream"]["schema"]["$ref"],
            "#/components/schemas/ServerSentEvent"
        );
    }
}
