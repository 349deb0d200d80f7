//! ONNX Runtime sessions (ort, runtime library loaded at run time) and runtime discovery.
//!
//! Owns finding `libonnxruntime`, building sessions, checking a model's inputs and outputs
//! against what a stage expects, and the small image resampling the ONNX stages share. Owns no
//! model-specific decoding (that lives in `features::dinov2` and `segment::sam`).
//!
//! The runtime is found, in order: an explicit path (the CLI's flag), `ORT_DYLIB_PATH`, then
//! the `onnxruntime` Python package (`pip install onnxruntime==1.31.1` ships the library in
//! `site-packages/onnxruntime/capi/`). It is loaded once per process: ONNX Runtime allows one
//! environment per process, so [`OnnxRuntime::init`] hands out one shared `&'static` value.

use std::ffi::OsString;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use ort::session::Session;
use ort::value::{DynValue, Tensor, TensorElementType, ValueType};

/// The ONNX Runtime release this crate is built and tested against (its C API version 1.31).
pub const ORT_RUNTIME_VERSION: &str = "1.31.1";

/// How to get a runtime; every "not found" error ends with it.
pub const INSTALL_HINT: &str =
    "install it with `pip install onnxruntime==1.31.1` (the wheel ships \
libonnxruntime in site-packages/onnxruntime/capi/), or set ORT_DYLIB_PATH to the path of \
libonnxruntime.so";

const ENV_VAR: &str = "ORT_DYLIB_PATH";

#[derive(Debug, thiserror::Error)]
pub enum OnnxError {
    #[error("ONNX Runtime library not found ({tried}); {hint}", hint = INSTALL_HINT)]
    RuntimeNotFound { tried: String },
    #[error("could not load ONNX Runtime from {path}: {reason}; {hint}", hint = INSTALL_HINT)]
    RuntimeLoad { reason: String, path: PathBuf },
    #[error(
        "ONNX Runtime is already loaded from {loaded} in this process; cannot switch to {path}"
    )]
    AlreadyLoaded { loaded: PathBuf, path: PathBuf },
    #[error("{reason}")]
    Runtime { reason: String },
    #[error("ONNX model not found: {path}")]
    ModelNotFound { path: PathBuf },
    #[error("could not build an ONNX Runtime session: {reason} ({path})")]
    Session { reason: String, path: PathBuf },
    #[error(
        "{role} model does not match: {problem}\n  expected: {expected}\n  model has: {has}\n  ({path})"
    )]
    Signature {
        role: String,
        problem: String,
        expected: String,
        has: String,
        path: PathBuf,
    },
    #[error("running the {role} model failed: {reason} ({path})")]
    Run {
        role: String,
        reason: String,
        path: PathBuf,
    },
    #[error("{role} model output `{name}`: {reason} ({path})")]
    Output {
        role: String,
        name: String,
        reason: String,
        path: PathBuf,
    },
}

/// Where the runtime library was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RuntimeSource {
    Explicit,
    EnvVar,
    PythonPackage,
}

/// The loaded ONNX Runtime: one per process.
pub struct OnnxRuntime {
    library: PathBuf,
    source: RuntimeSource,
    environment: ort::environment::Environment,
}

impl fmt::Debug for OnnxRuntime {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("OnnxRuntime")
            .field("library", &self.library)
            .field("source", &self.source)
            .finish()
    }
}

static RUNTIME: OnceLock<OnnxRuntime> = OnceLock::new();
static INIT_LOCK: Mutex<()> = Mutex::new(());

impl OnnxRuntime {
    /// Finds and loads the runtime (explicit path, then `ORT_DYLIB_PATH`, then the Python
    /// package) the first time; later calls return the same runtime. An explicit path that
    /// does not exist is an error even after loading, so a wrong flag is never ignored.
    pub fn init(explicit: Option<&Path>) -> Result<&'static OnnxRuntime, OnnxError> {
        if let Some(path) = explicit {
            if !path.exists() {
                return Err(OnnxError::RuntimeNotFound {
                    tried: format!("explicit path {} does not exist", path.display()),
                });
            }
        }
        // A poisoned lock only means another thread panicked mid-init; the OnceLock is still
        // consistent, so carry on.
        let _guard = INIT_LOCK.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(runtime) = RUNTIME.get() {
            if let Some(path) = explicit {
                if !same_file(path, &runtime.library) {
                    return Err(OnnxError::AlreadyLoaded {
                        loaded: runtime.library.clone(),
                        path: path.to_path_buf(),
                    });
                }
            }
            return Ok(runtime);
        }
        let (library, source) =
            discover_runtime(explicit, std::env::var_os(ENV_VAR), python_onnxruntime_dir)?;
        let builder = ort::init_from(&library).map_err(|e| OnnxError::RuntimeLoad {
            reason: e.to_string(),
            path: library.clone(),
        })?;
        let environment =
            builder
                .with_name("partpose")
                .build()
                .map_err(|e| OnnxError::RuntimeLoad {
                    reason: e.to_string(),
                    path: library.clone(),
                })?;
        Ok(RUNTIME.get_or_init(|| OnnxRuntime {
            library,
            source,
            environment,
        }))
    }

    /// The runtime if some earlier call loaded it.
    pub fn get() -> Option<&'static OnnxRuntime> {
        RUNTIME.get()
    }

    pub fn library_path(&self) -> &Path {
        &self.library
    }

    pub fn source(&self) -> RuntimeSource {
        self.source
    }

    /// Builds a session for `model` and reads its signature. `role` names the model in errors
    /// ("DINOv2", "SAM encoder").
    pub fn load_model(
        &self,
        model: &Path,
        role: &str,
        config: &SessionConfig,
    ) -> Result<OnnxModel, OnnxError> {
        if !model.is_file() {
            return Err(OnnxError::ModelNotFound {
                path: model.to_path_buf(),
            });
        }
        let session_err = |reason: String| OnnxError::Session {
            reason,
            path: model.to_path_buf(),
        };
        let mut builder =
            Session::builder(&self.environment).map_err(|e| session_err(e.to_string()))?;
        if config.intra_threads > 0 {
            builder = builder
                .with_intra_threads(config.intra_threads)
                .map_err(|e| session_err(e.to_string()))?;
        }
        let session = builder
            .commit_from_file(model)
            .map_err(|e| session_err(e.to_string()))?;
        let signature = ModelSignature {
            inputs: session
                .inputs()
                .iter()
                .map(TensorInfo::from_outlet)
                .collect(),
            outputs: session
                .outputs()
                .iter()
                .map(TensorInfo::from_outlet)
                .collect(),
        };
        Ok(OnnxModel {
            session,
            signature,
            path: model.to_path_buf(),
            role: role.to_string(),
        })
    }
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    }
}

/// Session settings shared by the ONNX stages.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct SessionConfig {
    /// Intra-op threads; 0 leaves ONNX Runtime's default (one per core).
    pub intra_threads: usize,
}

/// Resolves the runtime library path without loading it. `env_value` is `ORT_DYLIB_PATH`'s
/// value; `python_dir` returns the `onnxruntime` package directory (called only when needed).
/// A path given explicitly or through the variable must exist: a wrong setting is reported,
/// not silently replaced by another library.
pub fn discover_runtime(
    explicit: Option<&Path>,
    env_value: Option<OsString>,
    python_dir: impl FnOnce() -> Option<PathBuf>,
) -> Result<(PathBuf, RuntimeSource), OnnxError> {
    if let Some(path) = explicit {
        return library_at(path)
            .map(|p| (p, RuntimeSource::Explicit))
            .ok_or_else(|| OnnxError::RuntimeNotFound {
                tried: format!(
                    "explicit path {} has no ONNX Runtime library",
                    path.display()
                ),
            });
    }
    if let Some(value) = env_value.filter(|v| !v.is_empty()) {
        let path = PathBuf::from(value);
        return library_at(&path)
            .map(|p| (p, RuntimeSource::EnvVar))
            .ok_or_else(|| OnnxError::RuntimeNotFound {
                tried: format!("{ENV_VAR}={} has no ONNX Runtime library", path.display()),
            });
    }
    let mut tried = format!("no explicit path; {ENV_VAR} unset");
    match python_dir() {
        Some(dir) => {
            let capi = dir.join("capi");
            if let Some(lib) = library_in_dir(&capi) {
                return Ok((lib, RuntimeSource::PythonPackage));
            }
            tried.push_str(&format!("; no libonnxruntime in {}", capi.display()));
        }
        None => tried.push_str("; python3 has no `onnxruntime` package"),
    }
    Err(OnnxError::RuntimeNotFound { tried })
}

/// A library file, or the runtime library inside a directory.
fn library_at(path: &Path) -> Option<PathBuf> {
    if path.is_file() {
        Some(path.to_path_buf())
    } else if path.is_dir() {
        library_in_dir(path)
    } else {
        None
    }
}

/// `libonnxruntime.so*` (`.dylib` on macOS, `onnxruntime.dll` on Windows) in `dir`; the last
/// name in sorted order, so a versioned file wins over a bare symlink deterministically. The
/// providers' helper libraries (`libonnxruntime_providers_*`) are not the runtime.
fn library_in_dir(dir: &Path) -> Option<PathBuf> {
    let prefix = format!("{}onnxruntime", std::env::consts::DLL_PREFIX);
    let suffix = std::env::consts::DLL_SUFFIX;
    let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| {
            let Some(name) = p.file_name().and_then(|n| n.to_str()) else {
                return false;
            };
            let Some(rest) = name.strip_prefix(&prefix) else {
                return false;
            };
            // `libonnxruntime.so`, `libonnxruntime.so.1.31.1`, `libonnxruntime.1.31.1.dylib`.
            (rest.starts_with(suffix) || (rest.starts_with('.') && rest.ends_with(suffix)))
                && p.is_file()
        })
        .collect();
    found.sort();
    found.pop()
}

/// The `onnxruntime` Python package directory, asking `python3` (then `python`).
pub fn python_onnxruntime_dir() -> Option<PathBuf> {
    const SCRIPT: &str = "import onnxruntime, os; print(os.path.dirname(onnxruntime.__file__))";
    ["python3", "python"].iter().find_map(|python| {
        let out = std::process::Command::new(python)
            .args(["-c", SCRIPT])
            .stderr(std::process::Stdio::null())
            .output()
            .ok()?;
        if !out.status.success() {
            return None;
        }
        let dir = String::from_utf8(out.stdout).ok()?;
        let dir = PathBuf::from(dir.trim());
        dir.is_dir().then_some(dir)
    })
}

/// One model input or output as the model declares it; `-1` marks a dynamic dimension.
#[derive(Debug, Clone, PartialEq)]
pub struct TensorInfo {
    pub name: String,
    /// Element type (`f32`, `u8`, `i64`, …), or the value kind for non-tensors.
    pub elem: String,
    pub shape: Vec<i64>,
}

impl TensorInfo {
    fn from_outlet(outlet: &ort::value::Outlet) -> Self {
        let (elem, shape) = match outlet.dtype() {
            ValueType::Tensor { ty, shape, .. } => (ty.to_string(), shape.to_vec()),
            other => (other.to_string(), Vec::new()),
        };
        Self {
            name: outlet.name().to_string(),
            elem,
            shape,
        }
    }

    pub fn is_f32(&self) -> bool {
        self.elem == TensorElementType::Float32.to_string()
    }

    pub fn is_u8(&self) -> bool {
        self.elem == TensorElementType::Uint8.to_string()
    }

    /// Dimension `i` if it is static.
    pub fn static_dim(&self, i: usize) -> Option<usize> {
        self.shape
            .get(i)
            .and_then(|&d| usize::try_from(d).ok())
            .filter(|&d| d > 0)
    }
}

impl fmt::Display for TensorInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {}{}", self.name, self.elem, DimsDisplay(&self.shape))
    }
}

struct DimsDisplay<'a>(&'a [i64]);

impl fmt::Display for DimsDisplay<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("[")?;
        for (i, d) in self.0.iter().enumerate() {
            if i > 0 {
                f.write_str(",")?;
            }
            if *d < 0 {
                f.write_str("?")?;
            } else {
                write!(f, "{d}")?;
            }
        }
        f.write_str("]")
    }
}

/// A model's declared inputs and outputs.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelSignature {
    pub inputs: Vec<TensorInfo>,
    pub outputs: Vec<TensorInfo>,
}

impl ModelSignature {
    pub fn input(&self, name: &str) -> Option<&TensorInfo> {
        self.inputs.iter().find(|t| t.name == name)
    }

    pub fn output(&self, name: &str) -> Option<&TensorInfo> {
        self.outputs.iter().find(|t| t.name == name)
    }
}

impl fmt::Display for ModelSignature {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let list = |ts: &[TensorInfo]| ts.iter().map(|t| t.to_string()).collect::<Vec<_>>();
        write!(
            f,
            "inputs ({}) -> outputs ({})",
            list(&self.inputs).join(", "),
            list(&self.outputs).join(", ")
        )
    }
}

/// What a stage needs of one input or output: name, element type and rank, with the
/// dimensions that must have a given size (where the model declares them statically).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TensorSpec {
    pub name: &'static str,
    pub elem: TensorElementType,
    /// `Some(n)`: must be n when static; `None`: any size.
    pub dims: &'static [Option<i64>],
}

impl TensorSpec {
    /// Why `info` does not satisfy this spec, if it does not.
    fn mismatch(&self, info: &TensorInfo) -> Option<String> {
        if info.elem != self.elem.to_string() {
            return Some(format!(
                "`{}` is {} but must be {}",
                self.name, info.elem, self.elem
            ));
        }
        if info.shape.len() != self.dims.len() {
            return Some(format!(
                "`{}` has rank {} but must have rank {}",
                self.name,
                info.shape.len(),
                self.dims.len()
            ));
        }
        for (i, (want, have)) in self.dims.iter().zip(&info.shape).enumerate() {
            if let Some(want) = want {
                if *have >= 0 && have != want {
                    return Some(format!(
                        "`{}` dimension {i} is {have} but must be {want}",
                        self.name
                    ));
                }
            }
        }
        None
    }
}

impl fmt::Display for TensorSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let dims: Vec<i64> = self.dims.iter().map(|d| d.unwrap_or(-1)).collect();
        write!(f, "{} {}{}", self.name, self.elem, DimsDisplay(&dims))
    }
}

/// Lists specs the way [`ModelSignature`] lists a model, for "expected" in errors.
pub fn describe_specs(inputs: &[TensorSpec], outputs: &[TensorSpec]) -> String {
    let list = |ts: &[TensorSpec]| ts.iter().map(|t| t.to_string()).collect::<Vec<_>>();
    format!(
        "inputs ({}) -> outputs ({})",
        list(inputs).join(", "),
        list(outputs).join(", ")
    )
}

/// A typed input tensor for [`OnnxModel::run`].
#[derive(Debug, Clone, PartialEq)]
pub enum InputTensor {
    F32 { shape: Vec<usize>, data: Vec<f32> },
    U8 { shape: Vec<usize>, data: Vec<u8> },
}

/// A float output copied out of the session.
#[derive(Debug, Clone, PartialEq)]
pub struct OutputTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// A session with its declared signature and the file it came from (for error messages).
pub struct OnnxModel {
    session: Session,
    signature: ModelSignature,
    path: PathBuf,
    role: String,
}

impl fmt::Debug for OnnxModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("OnnxModel")
            .field("role", &self.role)
            .field("path", &self.path)
            .field("signature", &self.signature)
            .finish()
    }
}

impl OnnxModel {
    pub fn signature(&self) -> &ModelSignature {
        &self.signature
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn role(&self) -> &str {
        &self.role
    }

    /// Checks that every spec in `inputs` and `outputs` is present and compatible. Extra
    /// outputs are fine (exports often add some); an extra input is not, since we could not
    /// feed it. The error lists what the model has and what was expected.
    pub fn check(&self, inputs: &[TensorSpec], outputs: &[TensorSpec]) -> Result<(), OnnxError> {
        let mut problems = Vec::new();
        for spec in inputs {
            match self.signature.input(spec.name) {
                Some(info) => problems.extend(spec.mismatch(info)),
                None => problems.push(format!("input `{}` is missing", spec.name)),
            }
        }
        for info in &self.signature.inputs {
            if !inputs.iter().any(|s| s.name == info.name) {
                problems.push(format!("unexpected input `{}`", info.name));
            }
        }
        for spec in outputs {
            match self.signature.output(spec.name) {
                Some(info) => problems.extend(spec.mismatch(info)),
                None => problems.push(format!("output `{}` is missing", spec.name)),
            }
        }
        if problems.is_empty() {
            Ok(())
        } else {
            Err(self.signature_error(problems.join("; "), describe_specs(inputs, outputs)))
        }
    }

    /// A [`OnnxError::Signature`] for this model.
    pub fn signature_error(&self, problem: String, expected: String) -> OnnxError {
        OnnxError::Signature {
            role: self.role.clone(),
            problem,
            expected,
            has: self.signature.to_string(),
            path: self.path.clone(),
        }
    }

    /// An [`OnnxError::Output`] for this model.
    pub fn output_error(&self, name: &str, reason: String) -> OnnxError {
        OnnxError::Output {
            role: self.role.clone(),
            name: name.to_string(),
            reason,
            path: self.path.clone(),
        }
    }

    /// Runs the model on named inputs and copies out the named float outputs, in order.
    pub fn run(
        &mut self,
        inputs: Vec<(&str, InputTensor)>,
        outputs: &[&str],
    ) -> Result<Vec<OutputTensor>, OnnxError> {
        let run_err = |reason: String, role: &str, path: &Path| OnnxError::Run {
            role: role.to_string(),
            reason,
            path: path.to_path_buf(),
        };
        let mut values: Vec<(String, DynValue)> = Vec::with_capacity(inputs.len());
        for (name, tensor) in inputs {
            let value = match tensor {
                InputTensor::F32 { shape, data } => {
                    Tensor::from_array((shape, data)).map(|t| t.into_dyn())
                }
                InputTensor::U8 { shape, data } => {
                    Tensor::from_array((shape, data)).map(|t| t.into_dyn())
                }
            }
            .map_err(|e| run_err(format!("input `{name}`: {e}"), &self.role, &self.path))?;
            values.push((name.to_string(), value));
        }
        let result = self
            .session
            .run(values)
            .map_err(|e| run_err(e.to_string(), &self.role, &self.path))?;
        let mut out = Vec::with_capacity(outputs.len());
        for &name in outputs {
            let Some(value) = result.get(name) else {
                return Err(OnnxError::Output {
                    role: self.role.clone(),
                    name: name.to_string(),
                    reason: "not produced by the model".to_string(),
                    path: self.path.clone(),
                });
            };
            let (shape, data) =
                value
                    .try_extract_tensor::<f32>()
                    .map_err(|e| OnnxError::Output {
                        role: self.role.clone(),
                        name: name.to_string(),
                        reason: e.to_string(),
                        path: self.path.clone(),
                    })?;
            out.push(OutputTensor {
                shape: shape.iter().map(|&d| d.max(0) as usize).collect(),
                data: data.to_vec(),
            });
        }
        Ok(out)
    }
}

/// Bilinear resize of an RGB image to `width`×`height`, as interleaved f32 in 0–255, with
/// pixel centres aligned (source = (dst + 0.5)·scale − 0.5, clamped at the border; the
/// convention of OpenCV's INTER_LINEAR and PyTorch's `align_corners=False`). No antialiasing:
/// the ONNX stages downscale by at most ~3×.
pub fn resize_rgb_bilinear(rgb: &image::RgbImage, width: u32, height: u32) -> Vec<f32> {
    let (sw, sh) = rgb.dimensions();
    let src = rgb.as_raw();
    let xs = axis_taps(sw, width);
    let ys = axis_taps(sh, height);
    let mut out = Vec::with_capacity(width as usize * height as usize * 3);
    for &(y0, y1, fy) in &ys {
        for &(x0, x1, fx) in &xs {
            for c in 0..3 {
                let at = |x: usize, y: usize| src[(y * sw as usize + x) * 3 + c] as f32;
                let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
                let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
                out.push(top * (1.0 - fy) + bottom * fy);
            }
        }
    }
    out
}

/// For each destination index along an axis: the two source indices and the weight of the
/// second, pixel-centre aligned and clamped.
fn axis_taps(src_len: u32, dst_len: u32) -> Vec<(usize, usize, f32)> {
    let scale = src_len as f32 / dst_len.max(1) as f32;
    let last = src_len.saturating_sub(1) as f32;
    (0..dst_len)
        .map(|d| {
            let s = ((d as f32 + 0.5) * scale - 0.5).clamp(0.0, last);
            let s0 = s.floor();
            let s1 = (s0 + 1.0).min(last);
            (s0 as usize, s1 as usize, s - s0)
        })
        .collect()
}

/// Bilinear sample of a single-channel plane at continuous pixel-centre coordinates (x, y),
/// clamped to the border.
pub fn sample_plane_bilinear(plane: &[f32], width: usize, height: usize, x: f32, y: f32) -> f32 {
    if width == 0 || height == 0 {
        return 0.0;
    }
    let x = x.clamp(0.0, (width - 1) as f32);
    let y = y.clamp(0.0, (height - 1) as f32);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(width - 1), (y0 + 1).min(height - 1));
    let (fx, fy) = (x - x0 as f32, y - y0 as f32);
    let at = |x: usize, y: usize| plane[y * width + x];
    let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
    let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
    top * (1.0 - fy) + bottom * fy
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("partpose-onnx-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir)
            .map(|_| dir)
            .unwrap_or_default()
    }

    #[test]
    fn discovery_prefers_explicit_then_env_then_python() {
        let dir = temp_dir("order");
        let capi = dir.join("capi");
        std::fs::create_dir_all(&capi).unwrap();
        let py_lib = capi.join("libonnxruntime.so.1.31.1");
        std::fs::write(&py_lib, b"").unwrap();
        std::fs::write(capi.join("libonnxruntime_providers_shared.so"), b"").unwrap();
        let explicit = dir.join("explicit.so");
        std::fs::write(&explicit, b"").unwrap();

        let (p, s) = discover_runtime(Some(&explicit), Some(py_lib.clone().into()), || {
            Some(dir.clone())
        })
        .unwrap();
        assert_eq!((p, s), (explicit.clone(), RuntimeSource::Explicit));
        let (p, s) =
            discover_runtime(None, Some(explicit.clone().into()), || Some(dir.clone())).unwrap();
        assert_eq!((p, s), (explicit.clone(), RuntimeSource::EnvVar));
        // An empty variable counts as unset; the providers' helper library is not the runtime.
        let (p, s) = discover_runtime(None, Some(OsString::new()), || Some(dir.clone())).unwrap();
        assert_eq!((p, s), (py_lib, RuntimeSource::PythonPackage));
    }

    #[test]
    fn missing_runtime_says_how_to_install() {
        let dir = temp_dir("missing");
        let err = discover_runtime(None, None, || Some(dir.clone())).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("pip install onnxruntime==1.31.1"), "{msg}");
        assert!(msg.contains("ORT_DYLIB_PATH"), "{msg}");
        assert!(
            msg.contains(&dir.join("capi").display().to_string()),
            "{msg}"
        );

        let bad = dir.join("nope.so");
        let msg = discover_runtime(None, Some(bad.clone().into()), || None)
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains(&format!("ORT_DYLIB_PATH={}", bad.display())),
            "{msg}"
        );
        assert!(msg.contains("pip install onnxruntime==1.31.1"), "{msg}");
    }

    #[test]
    fn resize_keeps_pixel_centres() {
        // A 4-pixel ramp upsampled 2×: destination 0 sits a quarter pixel before source 0 and
        // is clamped; destination 3 is at source 1.25.
        let img = image::RgbImage::from_fn(4, 1, |x, _| image::Rgb([(x * 40) as u8, 0, 0]));
        let out = resize_rgb_bilinear(&img, 8, 1);
        let red: Vec<f32> = out.chunks(3).map(|p| p[0]).collect();
        assert_eq!(red, vec![0.0, 10.0, 30.0, 50.0, 70.0, 90.0, 110.0, 120.0]);
    }

    #[test]
    fn spec_mismatch_names_the_dimension() {
        let spec = TensorSpec {
            name: "pixel_values",
            elem: TensorElementType::Float32,
            dims: &[Some(1), Some(3), None, None],
        };
        let info = TensorInfo {
            name: "pixel_values".into(),
            elem: "f32".into(),
            shape: vec![1, 4, -1, -1],
        };
        assert_eq!(
            spec.mismatch(&info).as_deref(),
            Some("`pixel_values` dimension 1 is 4 but must be 3")
        );
        assert_eq!(info.to_string(), "pixel_values f32[1,4,?,?]");
    }
}
