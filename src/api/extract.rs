//! The input extractors of the handlers: JSON bodies, path and query parameters whose
//! rejections are [`ApiError`]s (with the codes [`super::error`] maps them to), so a
//! malformed request gets the same `{"error", "message", "detail"}` shape as any other
//! failure.
//!
//! Every request body of the API is a JSON object (the document says `type: object`).
//! serde's derived structs also accept a JSON array of the fields in order, so
//! [`ApiJson`] asks the parser for a map and nothing else: an array, like any other
//! non-object, is 422 `invalid_body`, whichever endpoint it is sent to.

use super::ApiError;
use axum::extract::{FromRequest, FromRequestParts, Request};
use serde::de::{self, DeserializeOwned, Deserializer, MapAccess, Visitor};
use std::marker::PhantomData;

/// JSON object body whose rejection is an [`ApiError`] (422 `invalid_body` for a bad
/// body or one that is not an object, 413, 415).
pub struct ApiJson<T>(pub T);

impl<T, S> FromRequest<S> for ApiJson<T>
where
    T: DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let axum::Json(Object(value)) = axum::Json::<Object<T>>::from_request(req, state).await?;
        Ok(ApiJson(value))
    }
}

/// `T` read from a JSON object only (see the module docs).
struct Object<T>(T);

impl<'de, T: de::Deserialize<'de>> de::Deserialize<'de> for Object<T> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct ObjectVisitor<T>(PhantomData<T>);

        impl<'de, T: de::Deserialize<'de>> Visitor<'de> for ObjectVisitor<T> {
            type Value = Object<T>;

            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a JSON object")
            }

            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<Self::Value, A::Error> {
                T::deserialize(de::value::MapAccessDeserializer::new(map)).map(Object)
            }
        }

        deserializer.deserialize_map(ObjectVisitor(PhantomData))
    }
}

/// Path parameters whose rejection is an [`ApiError`] (422 `invalid_path`).
#[derive(FromRequestParts)]
#[from_request(via(axum::extract::Path), rejection(ApiError))]
pub struct ApiPath<T>(pub T);

/// Query parameters whose rejection is an [`ApiError`] (400 `invalid_query`).
#[derive(FromRequestParts)]
#[from_request(via(axum::extract::Query), rejection(ApiError))]
pub struct ApiQuery<T>(pub T);
