//! The one error type of the core: every variant says what the caller must fix.

/// What went wrong, in terms the caller can act on.
///
/// `arg` names the argument at fault with the spelling the Python API uses, so that the
/// binding can pass the message through unchanged.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A point set has fewer points than the algorithm needs.
    #[error("`{arg}` must have at least {min} points, got {got}")]
    TooFewPoints {
        /// The argument at fault.
        arg: &'static str,
        /// The least number of points the algorithm accepts.
        min: usize,
        /// The number of points given.
        got: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("`{arg}` has a non-finite value (NaN or inf) in row {index}")]
    NonFinite {
        /// The argument at fault.
        arg: &'static str,
        /// The first row holding a non-finite value.
        index: usize,
    },
    /// A coordinate is so large that squared distances would overflow.
    #[error(
        "`{arg}` has a coordinate beyond +-{limit:e} in row {index} (squared distances would \
         overflow): rescale the data"
    )]
    CoordinateTooLarge {
        /// The argument at fault.
        arg: &'static str,
        /// The first row holding such a coordinate.
        index: usize,
        /// The largest magnitude accepted ([`crate::points::MAX_COORDINATE`]).
        limit: f64,
    },
    /// An array does not have the shape the function needs.
    #[error("`{arg}` must have shape {expected}, got {got}")]
    ShapeMismatch {
        /// The argument at fault.
        arg: &'static str,
        /// The expected shape, e.g. `(N, 3)`.
        expected: String,
        /// The shape given.
        got: String,
    },
    /// A scalar parameter is out of its valid range.
    #[error("`{arg}` = {value} is invalid: it must be {expected}")]
    InvalidParameter {
        /// The argument at fault.
        arg: &'static str,
        /// The value given.
        value: f64,
        /// What a valid value is, e.g. `"> 0"`.
        expected: &'static str,
    },
    /// The input is of the right shape but geometrically unusable (all collinear, all
    /// identical, ...).
    #[error("`{arg}` is degenerate: {reason}")]
    Degenerate {
        /// The argument at fault.
        arg: &'static str,
        /// Why the input cannot be used.
        reason: String,
    },
    /// A 4x4 matrix that must be a rigid transform is not one.
    #[error("`{arg}` is not a rigid transform: {reason}")]
    NotRigid {
        /// The argument at fault.
        arg: &'static str,
        /// What is wrong with it (not orthonormal, a reflection, a bad last row, ...).
        reason: String,
    },
    /// An index refers past the end of the array it indexes.
    #[error("`{arg}` holds index {index}, out of range for {len} items")]
    IndexOutOfRange {
        /// The argument at fault.
        arg: &'static str,
        /// The offending index.
        index: usize,
        /// The number of items that can be indexed.
        len: usize,
    },
    /// Two clouds could not be registered, or the result could not be vouched for: too few
    /// distinctive features, an ambiguous match, too little overlap.
    #[error("registration failed: {reason}")]
    RegistrationFailed {
        /// What failed, with the measured numbers.
        reason: String,
    },
    /// Encoded bytes (a compressed stream) that do not decode.
    #[error("`{arg}` is corrupt at byte {offset}: {reason}")]
    CorruptData {
        /// The argument at fault.
        arg: &'static str,
        /// The input offset of the first bad byte or run.
        offset: usize,
        /// What is wrong.
        reason: &'static str,
    },
    /// A file that does not hold what its format says, at a line.
    #[error("{path}:{line}: {reason}")]
    FileFormat {
        /// The file read.
        path: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong there.
        reason: String,
    },
    /// A file could not be read.
    #[error("{path}: {reason}")]
    Io {
        /// The file.
        path: String,
        /// What the operating system said.
        reason: String,
    },
    /// A thread pool of the requested size could not be built.
    #[error("a thread pool of {num_threads} threads could not be built: {reason}")]
    ThreadPool {
        /// The requested number of threads.
        num_threads: usize,
        /// What rayon said.
        reason: String,
    },
}

/// The core's result type.
pub type Result<T> = std::result::Result<T, Error>;
