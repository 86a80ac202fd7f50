//! Why the camera could not render, and the environment variable its messages name.

use thiserror::Error;

/// The environment variable that overrides the adapter choice.
pub const ADAPTER_ENV: &str = "ENDOTWIN_ADAPTER";

/// Why the camera could not render.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum RenderError {
    /// No graphics adapter of the requested kind exists.
    #[error("render: no graphics adapter for `{wanted}` (found: {found}); install Mesa's llvmpipe (GL via EGL) or lavapipe (`apt-get install mesa-vulkan-drivers`), or set {ADAPTER_ENV}=auto")]
    NoAdapter {
        /// The requested choice.
        wanted: String,
        /// The adapters that were found, if any.
        found: String,
    },
    /// The adapter choice is not one of `auto`, `gl`, `vulkan`.
    #[error("render: adapter choice {value:?} from {source_name} is not one of auto, gl, vulkan")]
    BadAdapterChoice {
        /// The value given.
        value: String,
        /// Where it came from (`ENDOTWIN_ADAPTER` or `camera.adapter`).
        source_name: &'static str,
    },
    /// A camera configuration field is out of range.
    #[error("render: {field}: {reason}")]
    BadCamera {
        /// The field, e.g. `camera.width`.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// A light configuration field is out of range.
    #[error("render: {field}: {reason}")]
    BadLights {
        /// The field, e.g. `lights.count`.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The phantom's mesh cannot be drawn.
    #[error("render: phantom {phantom:?} mesh: {reason}")]
    BadMesh {
        /// The phantom's name.
        phantom: String,
        /// What is wrong.
        reason: String,
    },
    /// The camera pose is not finite.
    #[error("render: camera pose is not finite: {0}")]
    BadPose(String),
    /// The adapter refused the device or a resource.
    #[error("render: on adapter {adapter}: {reason}")]
    Device {
        /// The adapter's name and backend.
        adapter: String,
        /// What failed.
        reason: String,
    },
    /// Writing a dataset file failed.
    #[error("render dataset: {path}: {reason}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// What failed.
        reason: String,
    },
}
