//! The HTTP error type: every REST error is answered as `{"error": "..."}` with a status, and
//! every domain error enum maps to one here (one `From` each), so domain modules never name a
//! status code. Also the extractors whose rejections answer the same way.

use axum::Json;
use axum::extract::rejection::{JsonRejection, PathRejection};
use axum::extract::{FromRequest, FromRequestParts};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};

use crate::calibration::CalibrationError;
use crate::events::EventError;
use crate::export::ExportError;
use crate::markers::MarkerError;
use crate::sessions::SessionError;
use crate::storage::StorageError;
use crate::tools::ToolError;

/// An error answered as `{"error": "..."}` with a status.
#[derive(Debug)]
pub struct ApiError {
    pub status: StatusCode,
    pub message: String,
    /// More fields of the error body besides `error` (e.g. the residuals of a refused fit).
    pub detail: serde_json::Map<String, serde_json::Value>,
}

/// Numbers the internal errors of this process, so a body's id finds its log line.
static INTERNAL_ERRORS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);

impl ApiError {
    pub fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
            detail: serde_json::Map::new(),
        }
    }
    /// Adds a field to the error body.
    pub fn with(mut self, key: &str, value: serde_json::Value) -> Self {
        self.detail.insert(key.to_owned(), value);
        self
    }
    pub fn bad_request(message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, message)
    }
    pub fn not_found(what: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, what)
    }
    pub fn conflict(message: impl Into<String>) -> Self {
        Self::new(StatusCode::CONFLICT, message)
    }
    pub fn unprocessable(message: impl Into<String>) -> Self {
        Self::new(StatusCode::UNPROCESSABLE_ENTITY, message)
    }
    /// A 500: its message goes to the log only (see `IntoResponse`).
    pub fn internal(message: impl Into<String>) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, message)
    }
}

impl std::fmt::Display for ApiError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({})", self.message, self.status)
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        // A 500's text is internal (database errors, paths): the log gets it, under an id the
        // body gives, and the body nothing else.
        if self.status == StatusCode::INTERNAL_SERVER_ERROR {
            let id = INTERNAL_ERRORS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            tracing::error!("internal error, id {id}: {}", self.message);
            return (
                self.status,
                Json(serde_json::json!({"error": format!("internal error, id {id}")})),
            )
                .into_response();
        }
        if self.status.is_server_error() {
            tracing::error!("{}", self.message);
        }
        let mut body = self.detail;
        body.insert("error".to_owned(), self.message.into());
        (self.status, Json(serde_json::Value::Object(body))).into_response()
    }
}

impl From<StorageError> for ApiError {
    fn from(e: StorageError) -> Self {
        match e {
            StorageError::AlreadyRecording => Self::conflict("another session is recording"),
            other => Self::new(StatusCode::INTERNAL_SERVER_ERROR, other.to_string()),
        }
    }
}

impl From<JsonRejection> for ApiError {
    fn from(r: JsonRejection) -> Self {
        let status = match r {
            JsonRejection::MissingJsonContentType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            JsonRejection::BytesRejection(_) => StatusCode::PAYLOAD_TOO_LARGE,
            _ => StatusCode::BAD_REQUEST,
        };
        Self::new(status, format!("invalid request body: {}", r.body_text()))
    }
}

impl From<PathRejection> for ApiError {
    fn from(r: PathRejection) -> Self {
        Self::bad_request(format!("invalid path: {}", r.body_text()))
    }
}

/// `Json` whose rejections are `{"error": ...}`.
#[derive(Debug, FromRequest)]
#[from_request(via(Json), rejection(ApiError))]
pub struct ApiJson<T>(pub T);

/// `Path` whose rejections are `{"error": ...}`.
#[derive(Debug, FromRequestParts)]
#[from_request(via(axum::extract::Path), rejection(ApiError))]
pub struct ApiPath<T>(pub T);

impl From<ExportError> for ApiError {
    fn from(e: ExportError) -> Self {
        let status = match e {
            ExportError::Storage(e) => return e.into(),
            ExportError::BadOption(_) => StatusCode::BAD_REQUEST,
            ExportError::NoSession(_) => StatusCode::NOT_FOUND,
            ExportError::NoData(_) => StatusCode::UNPROCESSABLE_ENTITY,
            ExportError::RobotsUnavailable(_) | ExportError::Unavailable(_) => {
                StatusCode::SERVICE_UNAVAILABLE
            }
            ExportError::Write(_) | ExportError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        };
        ApiError::new(status, e.to_string())
    }
}

impl From<SessionError> for ApiError {
    fn from(e: SessionError) -> Self {
        let status = match e {
            SessionError::Storage(e) => return e.into(),
            SessionError::NotFound(_) | SessionError::NoCalibration(_) => StatusCode::NOT_FOUND,
            SessionError::Recording(_) => StatusCode::CONFLICT,
            SessionError::Invalid(_) => StatusCode::BAD_REQUEST,
        };
        ApiError::new(status, e.to_string())
    }
}

impl From<EventError> for ApiError {
    fn from(e: EventError) -> Self {
        let status = match e {
            EventError::Storage(e) => return e.into(),
            EventError::Session(e) => return e.into(),
            EventError::Invalid(_) => StatusCode::BAD_REQUEST,
            EventError::NotRecording { .. } => StatusCode::CONFLICT,
        };
        ApiError::new(status, e.to_string())
    }
}

impl From<CalibrationError> for ApiError {
    fn from(e: CalibrationError) -> Self {
        let status = match e {
            CalibrationError::Storage(e) => return e.into(),
            CalibrationError::RobotFitRefused {
                message,
                rms_m,
                residuals_m,
            } => {
                return ApiError::unprocessable(message)
                    .with("rms_m", serde_json::json!(rms_m))
                    .with("residuals_m", serde_json::json!(residuals_m));
            }
            CalibrationError::NotFound(_) => StatusCode::NOT_FOUND,
            CalibrationError::Recording(_) | CalibrationError::Conflict(_) => StatusCode::CONFLICT,
            CalibrationError::Invalid(_) => StatusCode::BAD_REQUEST,
            CalibrationError::Unsolvable(_) => StatusCode::UNPROCESSABLE_ENTITY,
            CalibrationError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        };
        ApiError::new(status, e.to_string())
    }
}

impl From<MarkerError> for ApiError {
    fn from(e: MarkerError) -> Self {
        let status = match e {
            MarkerError::Invalid(_) => StatusCode::BAD_REQUEST,
            MarkerError::Save(_) => StatusCode::INTERNAL_SERVER_ERROR,
        };
        ApiError::new(status, e.to_string())
    }
}

impl From<ToolError> for ApiError {
    fn from(e: ToolError) -> Self {
        let status = match e {
            ToolError::Storage(e) => return e.into(),
            ToolError::Invalid(_) => StatusCode::BAD_REQUEST,
            ToolError::NotFound(_) => StatusCode::NOT_FOUND,
            ToolError::Conflict(_) => StatusCode::CONFLICT,
            ToolError::Unsolvable(_) => StatusCode::UNPROCESSABLE_ENTITY,
            ToolError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        };
        ApiError::new(status, e.to_string())
    }
}

impl From<crate::access::AccessError> for ApiError {
    fn from(e: crate::access::AccessError) -> Self {
        use crate::access::AccessError;
        let status = match e {
            AccessError::Invalid(_) => StatusCode::BAD_REQUEST,
            AccessError::Exists(_) => StatusCode::CONFLICT,
            AccessError::NoSuchToken(_) => StatusCode::NOT_FOUND,
            AccessError::Storage(e) => return e.into(),
        };
        ApiError::new(status, e.to_string())
    }
}

/// Every error's body (`crate::error::ApiError`); some add fields (e.g. a refused fit's
/// residuals).
#[derive(Debug, serde::Serialize, utoipa::ToSchema)]
pub struct ErrorBody {
    /// What was wrong, for a person to read.
    pub error: String,
}
