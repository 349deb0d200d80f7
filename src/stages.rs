//! The choice of the model-backed stages: the built-in classical ones, or ONNX models.

use crate::features::dinov2::{Dinov2Config, Dinov2Onnx};
use crate::features::{BuiltinFeatures, FeatureExtractor};
use crate::onnx::OnnxRuntime;
use crate::segment::sam::{SamConfig, SamOnnx};
use crate::segment::{RegionGrowing, Segmenter};
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// Both model-backed stages, as chosen (`--features`, `--segment`, `--ort-lib`).
#[derive(Debug, Clone, PartialEq)]
pub struct Stages {
    pub features: FeatureSpec,
    pub segment: SegmentSpec,
    /// The ONNX Runtime library (else ORT_DYLIB_PATH, else python's onnxruntime package).
    pub ort_lib: Option<PathBuf>,
}

impl Default for Stages {
    fn default() -> Self {
        Stages {
            features: FeatureSpec::Builtin,
            segment: SegmentSpec::Builtin,
            ort_lib: None,
        }
    }
}

impl Stages {
    /// The feature extractor and the segmenter, with the ONNX runtime loaded if either needs it.
    pub fn build(&self) -> anyhow::Result<(Box<dyn FeatureExtractor>, Box<dyn Segmenter>)> {
        let lib = self.ort_lib.as_deref();
        Ok((self.features.build(lib)?, self.segment.build(lib)?))
    }
}

/// `--features builtin|dinov2=MODEL.onnx`.
#[derive(Debug, Clone, PartialEq)]
pub enum FeatureSpec {
    Builtin,
    Dinov2(PathBuf),
}

impl FromStr for FeatureSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.split_once('=') {
            None if s == "builtin" => Ok(FeatureSpec::Builtin),
            Some(("dinov2", path)) if !path.is_empty() => Ok(FeatureSpec::Dinov2(path.into())),
            _ => Err(format!(
                "unknown feature extractor {s:?}: expected `builtin` or `dinov2=MODEL.onnx`"
            )),
        }
    }
}

/// `--segment builtin|sam=ENCODER.onnx,DECODER.onnx`.
#[derive(Debug, Clone, PartialEq)]
pub enum SegmentSpec {
    Builtin,
    Sam { encoder: PathBuf, decoder: PathBuf },
}

impl FromStr for SegmentSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "builtin" {
            return Ok(SegmentSpec::Builtin);
        }
        if let Some(("sam", paths)) = s.split_once('=') {
            if let Some((enc, dec)) = paths.split_once(',') {
                if !enc.is_empty() && !dec.is_empty() {
                    return Ok(SegmentSpec::Sam {
                        encoder: enc.into(),
                        decoder: dec.into(),
                    });
                }
            }
        }
        Err(format!(
            "unknown segmenter {s:?}: expected `builtin` or `sam=ENCODER.onnx,DECODER.onnx`"
        ))
    }
}

impl std::fmt::Display for FeatureSpec {
    /// As `--features` takes it.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FeatureSpec::Builtin => write!(f, "builtin"),
            FeatureSpec::Dinov2(path) => write!(f, "dinov2={}", path.display()),
        }
    }
}

impl std::fmt::Display for SegmentSpec {
    /// As `--segment` takes it.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SegmentSpec::Builtin => write!(f, "builtin"),
            SegmentSpec::Sam { encoder, decoder } => {
                write!(f, "sam={},{}", encoder.display(), decoder.display())
            }
        }
    }
}

impl FeatureSpec {
    pub fn build(&self, ort_lib: Option<&Path>) -> anyhow::Result<Box<dyn FeatureExtractor>> {
        Ok(match self {
            FeatureSpec::Builtin => Box::new(BuiltinFeatures::default()),
            FeatureSpec::Dinov2(path) => {
                let runtime = OnnxRuntime::init(ort_lib)?;
                Box::new(Dinov2Onnx::new(runtime, path, Dinov2Config::default())?)
            }
        })
    }
}

impl SegmentSpec {
    pub fn build(&self, ort_lib: Option<&Path>) -> anyhow::Result<Box<dyn Segmenter>> {
        Ok(match self {
            SegmentSpec::Builtin => Box::new(RegionGrowing::default()),
            SegmentSpec::Sam { encoder, decoder } => {
                let runtime = OnnxRuntime::init(ort_lib)?;
                Box::new(SamOnnx::new(
                    runtime,
                    encoder,
                    decoder,
                    SamConfig::default(),
                )?)
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_refuse_with_the_expected_forms() {
        assert_eq!("builtin".parse::<FeatureSpec>(), Ok(FeatureSpec::Builtin));
        assert_eq!(
            "dinov2=m.onnx".parse::<FeatureSpec>(),
            Ok(FeatureSpec::Dinov2("m.onnx".into()))
        );
        let err = "dino".parse::<FeatureSpec>().unwrap_err();
        assert!(err.contains("`builtin` or `dinov2=MODEL.onnx`"), "{err}");
        assert_eq!(
            "sam=e.onnx,d.onnx".parse::<SegmentSpec>(),
            Ok(SegmentSpec::Sam {
                encoder: "e.onnx".into(),
                decoder: "d.onnx".into()
            })
        );
        assert!("sam=e.onnx".parse::<SegmentSpec>().is_err());
    }
}
