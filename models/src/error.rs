//! The one error type of this crate.

/// Everything that can go wrong while setting up or running a model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A device string that is none of `cpu`, `cuda`, `cuda:N`.
    #[error("unknown device {spec:?}: expected `cpu`, `cuda` or `cuda:N`")]
    InvalidDevice {
        /// The string as given.
        spec: String,
    },
    /// A CUDA device was asked for, but libtorch sees no CUDA device: never a silent
    /// fall-back to the CPU.
    #[error("device {spec:?}: CUDA is not available: {reason}; use device cpu")]
    CudaUnavailable {
        /// The string as given.
        spec: String,
        /// Why: a CPU-only build, or no GPU or driver (see
        /// [`crate::device::cuda_unavailable_reason`]).
        reason: String,
    },
    /// A CUDA device index past the devices libtorch sees.
    #[error("device {spec:?}: only {count} CUDA device(s) visible")]
    NoSuchCudaDevice {
        /// The string as given.
        spec: String,
        /// How many CUDA devices libtorch sees.
        count: usize,
    },
    /// A model config that does not parse or is inconsistent.
    #[error("model config {origin}: {reason}")]
    Config {
        /// The file (or embedded name) it came from.
        origin: String,
        /// What is wrong, naming the key.
        reason: String,
    },
    /// An input of the wrong length, shape or range (a programming or data error
    /// caught before libtorch sees it).
    #[error("invalid input {what}: {reason}")]
    InvalidInput {
        /// Which input (`points`, `coords`, `gt_boxes`, ...).
        what: String,
        /// What is wrong with it, with the expected and found sizes.
        reason: String,
    },
    /// A weights file that cannot be read or written (missing, not safetensors, I/O).
    #[error("weights file {file}: {reason}")]
    WeightsFile {
        /// The file.
        file: String,
        /// What went wrong.
        reason: String,
    },
    /// A tensor the model has but the weights file lacks.
    #[error("weights file {file}: missing tensor `{name}` (the model expects shape {expected:?})")]
    WeightsMissing {
        /// The file.
        file: String,
        /// The weight key.
        name: String,
        /// Its shape in the model.
        expected: Vec<i64>,
    },
    /// A tensor in the weights file that the model does not have.
    #[error(
        "weights file {file}: unexpected tensor `{name}` of shape {found:?} (not in the model)"
    )]
    WeightsUnexpected {
        /// The file.
        file: String,
        /// The weight key.
        name: String,
        /// Its shape in the file.
        found: Vec<i64>,
    },
    /// A tensor whose shape in the file differs from the model's.
    #[error("weights file {file}: tensor `{name}` has shape {found:?} in the file, the model expects {expected:?}")]
    WeightsShape {
        /// The file.
        file: String,
        /// The weight key.
        name: String,
        /// Its shape in the model.
        expected: Vec<i64>,
        /// Its shape in the file.
        found: Vec<i64>,
    },
    /// An error raised by libtorch.
    #[error(transparent)]
    Tch(#[from] tch::TchError),
}
