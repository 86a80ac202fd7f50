//! VDEN inference (paper section II.A): the ViT depth network, trained in `tools/vden/` and
//! exported to ONNX, run through ONNX Runtime (`ort`, the library loaded dynamically).
//!
//! Two models ship, each with a JSON card beside it (`assets/vden-small.json` next to
//! `assets/vden-small.onnx`, the float network; `assets/vden-small-int8.{json,onnx}`, the same
//! network quantized to 8 bits by `tools/vden/quantize.py`, which the scenarios run by default).
//! The card fixes the contract between training and inference:
//!
//! * `input`: tensor name and NCHW shape `[1, 3, S, S]`, and the normalisation
//!   `x = (rgb * scale - mean) / std` per channel;
//! * `output`: tensor name, shape `[1, 1, S, S]` and meaning: `relative_depth` (depth up to an
//!   unknown positive scale and shift, larger = farther) or `inverse_depth` (converted here to
//!   `1 / max(v, eps)` so that larger is farther and the ROI's deepest-5 % rule applies).
//!
//! Preprocessing ([`Preprocessor`]): the frame is centre-cropped to a square, resized
//! (bilinear, pixel centres aligned) to S x S, and normalised. The network's S x S output is
//! mapped back over the crop at the frame's resolution (pixels outside the crop are NaN), so
//! the ROI is found in the frame's own pixel coordinates.
//!
//! Loading is checked up front, each failure one [`DepthError::Model`] naming the file: a
//! missing ONNX Runtime library, a missing model or card, a card that does not parse, or a
//! model whose input or output shape disagrees with the card.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use endotwin_hal::CameraFrame;
use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use ort::value::Tensor;
use serde::Deserialize;

use crate::depth::{DepthError, DepthEstimator, DepthKind, DepthMap};

/// How to load a VDEN model.
#[derive(Debug, Clone, PartialEq)]
pub struct VdenConfig {
    /// The ONNX model file.
    pub model: PathBuf,
    /// The model card; `None` = the model's path with the extension `.json`.
    pub card: Option<PathBuf>,
    /// The ONNX Runtime shared library; `None` = the `ORT_DYLIB_PATH` environment variable.
    pub ort_library: Option<PathBuf>,
    /// ONNX Runtime intra-op threads (at least 1).
    pub intra_threads: usize,
}

impl VdenConfig {
    /// A config for `model` with the card beside it, the library from `ORT_DYLIB_PATH` and one
    /// thread.
    pub fn new(model: impl Into<PathBuf>) -> Self {
        Self {
            model: model.into(),
            card: None,
            ort_library: None,
            intra_threads: 1,
        }
    }

    /// The card's path.
    pub fn card_path(&self) -> PathBuf {
        self.card
            .clone()
            .unwrap_or_else(|| self.model.with_extension("json"))
    }
}

/// The input normalisation of a model card.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct Normalisation {
    /// Multiplies the 8-bit value first (1/255).
    pub scale: f32,
    /// Per-channel mean subtracted after scaling (R, G, B).
    pub mean: [f32; 3],
    /// Per-channel standard deviation divided by (R, G, B).
    pub std: [f32; 3],
}

/// The input section of a model card.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct CardInput {
    /// The input tensor's name.
    pub name: String,
    /// NCHW shape, `[1, 3, S, S]`.
    pub shape: [i64; 4],
    /// The normalisation.
    pub normalisation: Normalisation,
}

/// What the network's output values mean.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputMeaning {
    /// Depth up to an unknown positive scale and shift (larger = farther).
    RelativeDepth,
    /// Inverse depth (disparity) up to scale: larger = nearer; converted on output.
    InverseDepth,
}

/// The output section of a model card.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct CardOutput {
    /// The output tensor's name.
    pub name: String,
    /// NCHW shape, `[1, 1, S, S]`.
    pub shape: [i64; 4],
    /// What the values mean.
    pub meaning: OutputMeaning,
}

/// The parts of the JSON model card inference needs (other fields are ignored).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ModelCard {
    /// Input tensor.
    pub input: CardInput,
    /// Output tensor.
    pub output: CardOutput,
}

impl ModelCard {
    /// Reads and checks a card; errors name the file.
    pub fn load(path: &Path) -> Result<Self, DepthError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            DepthError::Model(format!(
                "{}: cannot read the model card: {e}",
                path.display()
            ))
        })?;
        let card: ModelCard = serde_json::from_str(&text)
            .map_err(|e| DepthError::Model(format!("{}: bad model card: {e}", path.display())))?;
        let [n, c, h, w] = card.input.shape;
        if n != 1 || c != 3 || h <= 0 || w <= 0 {
            return Err(DepthError::Model(format!(
                "{}: input.shape must be [1, 3, H, W], got {:?}",
                path.display(),
                card.input.shape
            )));
        }
        let [on, oc, oh, ow] = card.output.shape;
        if on != 1 || oc != 1 || oh != h || ow != w {
            return Err(DepthError::Model(format!(
                "{}: output.shape must be [1, 1, {h}, {w}], got {:?}",
                path.display(),
                card.output.shape
            )));
        }
        if card
            .input
            .normalisation
            .std
            .iter()
            .any(|s| s.is_nan() || *s == 0.0)
        {
            return Err(DepthError::Model(format!(
                "{}: input.normalisation.std must be non-zero",
                path.display()
            )));
        }
        Ok(card)
    }

    /// The network's input size (width, height).
    pub fn size(&self) -> (usize, usize) {
        (self.input.shape[3] as usize, self.input.shape[2] as usize)
    }
}

/// Centre crop to a square, bilinear resize and normalisation into an NCHW buffer.
#[derive(Debug, Clone)]
pub struct Preprocessor {
    width: usize,
    height: usize,
    norm: Normalisation,
}

/// The square crop of a `w x h` frame: (x0, y0, side).
fn centre_crop(w: usize, h: usize) -> (usize, usize, usize) {
    let side = w.min(h);
    ((w - side) / 2, (h - side) / 2, side)
}

/// Bilinear sample weights of `n_out` output pixels over `n_in` input pixels (pixel centres
/// aligned: x_in = (x_out + 0.5) n_in / n_out - 0.5, clamped at the edges).
fn bilinear_taps(n_in: usize, n_out: usize) -> Vec<(usize, usize, f32)> {
    (0..n_out)
        .map(|o| {
            let x =
                ((o as f64 + 0.5) * n_in as f64 / n_out as f64 - 0.5).clamp(0.0, (n_in - 1) as f64);
            let i0 = x.floor() as usize;
            let i1 = (i0 + 1).min(n_in - 1);
            (i0, i1, (x - i0 as f64) as f32)
        })
        .collect()
}

impl Preprocessor {
    /// A preprocessor to `width x height` with the card's normalisation.
    pub fn new(width: usize, height: usize, norm: Normalisation) -> Self {
        Self {
            width,
            height,
            norm,
        }
    }

    /// Writes the normalised NCHW tensor of `frame` into `out` (resized to 3 x H x W).
    pub fn run(&self, frame: &CameraFrame, out: &mut Vec<f32>) {
        let (fw, fh) = (frame.width as usize, frame.height as usize);
        let (x0, y0, side) = centre_crop(fw, fh);
        let plane = self.width * self.height;
        out.clear();
        out.resize(3 * plane, 0.0);
        let n = &self.norm;
        let (mul, add): ([f32; 3], [f32; 3]) = (
            std::array::from_fn(|c| n.scale / n.std[c]),
            std::array::from_fn(|c| -n.mean[c] / n.std[c]),
        );
        let rgb = &frame.rgb;
        if side == self.width && side == self.height {
            for y in 0..self.height {
                let row = ((y0 + y) * fw + x0) * 3;
                for x in 0..self.width {
                    let p = row + 3 * x;
                    for c in 0..3 {
                        out[c * plane + y * self.width + x] = rgb[p + c] as f32 * mul[c] + add[c];
                    }
                }
            }
            return;
        }
        let (tx, ty) = (
            bilinear_taps(side, self.width),
            bilinear_taps(side, self.height),
        );
        for (y, &(ya, yb, fy)) in ty.iter().enumerate() {
            let (ra, rb) = ((y0 + ya) * fw, (y0 + yb) * fw);
            for (x, &(xa, xb, fx)) in tx.iter().enumerate() {
                let (a, b, c_, d) = (
                    (ra + x0 + xa) * 3,
                    (ra + x0 + xb) * 3,
                    (rb + x0 + xa) * 3,
                    (rb + x0 + xb) * 3,
                );
                for c in 0..3 {
                    let top = rgb[a + c] as f32 * (1.0 - fx) + rgb[b + c] as f32 * fx;
                    let bot = rgb[c_ + c] as f32 * (1.0 - fx) + rgb[d + c] as f32 * fx;
                    out[c * plane + y * self.width + x] =
                        (top * (1.0 - fy) + bot * fy) * mul[c] + add[c];
                }
            }
        }
    }
}

/// Maps the network's `sw x sh` output back over the square centre crop of a `fw x fh` frame
/// (bilinear); pixels outside the crop are NaN.
fn to_frame(values: &[f32], sw: usize, sh: usize, fw: usize, fh: usize) -> Vec<f32> {
    let (x0, y0, side) = centre_crop(fw, fh);
    if side == sw && side == sh && fw == sw && fh == sh {
        return values.to_vec();
    }
    let mut out = vec![f32::NAN; fw * fh];
    let (tx, ty) = (bilinear_taps(sw, side), bilinear_taps(sh, side));
    for (y, &(ya, yb, fy)) in ty.iter().enumerate() {
        for (x, &(xa, xb, fx)) in tx.iter().enumerate() {
            let top = values[ya * sw + xa] * (1.0 - fx) + values[ya * sw + xb] * fx;
            let bot = values[yb * sw + xa] * (1.0 - fx) + values[yb * sw + xb] * fx;
            out[(y0 + y) * fw + x0 + x] = top * (1.0 - fy) + bot * fy;
        }
    }
    out
}

/// The process-wide ONNX Runtime environment (ONNX Runtime allows one per process), created
/// on first use from the first library path asked for.
static ENVIRONMENT: OnceLock<Result<(PathBuf, ort::environment::Environment), String>> =
    OnceLock::new();

fn environment(library: &Path) -> Result<ort::environment::Environment, DepthError> {
    let r = ENVIRONMENT.get_or_init(|| {
        if !library.is_file() {
            return Err(format!(
                "{}: ONNX Runtime library not found (set ORT_DYLIB_PATH; scripts/setup.sh installs it)",
                library.display()
            ));
        }
        let builder = ort::init_from(library).map_err(|e| format!("{}: cannot load ONNX Runtime: {e}", library.display()))?;
        let env = builder.with_name("endotwin-vden").build().map_err(|e| format!("{}: cannot create the ONNX Runtime environment: {e}", library.display()))?;
        Ok((library.to_path_buf(), env))
    });
    match r {
        Ok((_, env)) => Ok(env.clone()),
        Err(msg) => Err(DepthError::Model(msg.clone())),
    }
}

/// The ONNX Runtime library path of `cfg` (the config's, else `ORT_DYLIB_PATH`).
pub fn library_path(cfg: &VdenConfig) -> Result<PathBuf, DepthError> {
    match &cfg.ort_library {
        Some(p) => Ok(p.clone()),
        None => std::env::var_os("ORT_DYLIB_PATH").map(PathBuf::from).ok_or_else(|| {
            DepthError::Model("ONNX Runtime library not set: ORT_DYLIB_PATH is unset (run `eval \"$(scripts/setup.sh)\"`)".into())
        }),
    }
}

/// The VDEN depth estimator: preprocessing, the ONNX network, and the output mapped back to
/// the frame. Named `vden` in outputs.
pub struct VdenEstimator {
    session: Session,
    card: ModelCard,
    model: PathBuf,
    pre: Preprocessor,
    input: Vec<f32>,
}

impl std::fmt::Debug for VdenEstimator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VdenEstimator")
            .field("model", &self.model)
            .field("card", &self.card)
            .finish_non_exhaustive()
    }
}

fn shape_of(outlet: &ort::value::Outlet) -> Option<Vec<i64>> {
    outlet.dtype().tensor_shape().map(|s| s.to_vec())
}

/// Whether an ONNX shape (-1 = dynamic) accepts the card's.
fn shape_agrees(onnx: &[i64], card: &[i64]) -> bool {
    onnx.len() == card.len() && onnx.iter().zip(card).all(|(a, b)| *a < 0 || a == b)
}

impl VdenEstimator {
    /// Loads the card, the ONNX Runtime library and the model, and checks that the model's
    /// input and output agree with the card.
    pub fn load(cfg: &VdenConfig) -> Result<Self, DepthError> {
        let card_path = cfg.card_path();
        if !cfg.model.is_file() {
            return Err(DepthError::Model(format!(
                "{}: no such model file (tools/vden/regenerate.sh builds it)",
                cfg.model.display()
            )));
        }
        let card = ModelCard::load(&card_path)?;
        let env = environment(&library_path(cfg)?)?;
        let m = cfg.model.display().to_string();
        let err = |e: &dyn std::fmt::Display| DepthError::Model(format!("{m}: {e}"));
        let mut builder = Session::builder(&env).map_err(|e| err(&e))?;
        builder = builder
            .with_optimization_level(GraphOptimizationLevel::Level3)
            .map_err(|e| err(&e))?;
        builder = builder
            .with_intra_threads(cfg.intra_threads.max(1))
            .map_err(|e| err(&e))?;
        builder = builder.with_inter_threads(1).map_err(|e| err(&e))?;
        builder = builder
            .with_intra_op_spinning(cfg.intra_threads > 1)
            .map_err(|e| err(&e))?;
        let session = builder.commit_from_file(&cfg.model).map_err(|e| err(&e))?;
        let input = session
            .inputs()
            .iter()
            .find(|o| o.name() == card.input.name)
            .ok_or_else(|| {
                err(&format!(
                    "has no input `{}` (the card {} names it); inputs: {:?}",
                    card.input.name,
                    card_path.display(),
                    session
                        .inputs()
                        .iter()
                        .map(|o| o.name())
                        .collect::<Vec<_>>()
                ))
            })?;
        let ishape = shape_of(input).unwrap_or_default();
        if !shape_agrees(&ishape, &card.input.shape) {
            return Err(err(&format!(
                "input `{}` has shape {:?}, but the card {} says {:?}",
                card.input.name,
                ishape,
                card_path.display(),
                card.input.shape
            )));
        }
        let output = session
            .outputs()
            .iter()
            .find(|o| o.name() == card.output.name)
            .ok_or_else(|| {
                err(&format!(
                    "has no output `{}` (the card {} names it)",
                    card.output.name,
                    card_path.display()
                ))
            })?;
        let oshape = shape_of(output).unwrap_or_default();
        if !shape_agrees(&oshape, &card.output.shape) {
            return Err(err(&format!(
                "output `{}` has shape {:?}, but the card {} says {:?}",
                card.output.name,
                oshape,
                card_path.display(),
                card.output.shape
            )));
        }
        let (w, h) = card.size();
        let pre = Preprocessor::new(w, h, card.input.normalisation.clone());
        Ok(Self {
            session,
            card,
            model: cfg.model.clone(),
            pre,
            input: Vec::new(),
        })
    }

    /// The model card.
    pub fn card(&self) -> &ModelCard {
        &self.card
    }

    /// Runs the network on an already normalised NCHW input (`3 x H x W` values) and returns
    /// its raw output (`H x W` values, as the card's `output.meaning` says).
    pub fn infer(&mut self, input: &[f32]) -> Result<Vec<f32>, DepthError> {
        let (w, h) = self.card.size();
        if input.len() != 3 * w * h {
            return Err(DepthError::Shape(format!(
                "VDEN input needs {} values, got {}",
                3 * w * h,
                input.len()
            )));
        }
        let tensor = Tensor::from_array(([1usize, 3, h, w], input.to_vec().into_boxed_slice()))
            .map_err(|e| DepthError::Inference(e.to_string()))?;
        let outputs = self
            .session
            .run(ort::inputs![self.card.input.name.as_str() => tensor])
            .map_err(|e| DepthError::Inference(format!("{}: {e}", self.model.display())))?;
        let (_, data) = outputs[self.card.output.name.as_str()]
            .try_extract_tensor::<f32>()
            .map_err(|e| DepthError::Inference(e.to_string()))?;
        if data.len() != w * h {
            return Err(DepthError::Shape(format!(
                "{}: output has {} values, expected {}",
                self.model.display(),
                data.len(),
                w * h
            )));
        }
        Ok(data.to_vec())
    }

    /// The normalised network input for `frame` (see [`Preprocessor`]).
    pub fn preprocess(&mut self, frame: &CameraFrame) -> &[f32] {
        self.pre.run(frame, &mut self.input);
        &self.input
    }
}

impl DepthEstimator for VdenEstimator {
    fn name(&self) -> &str {
        "vden"
    }

    fn estimate(&mut self, frame: &CameraFrame) -> Result<DepthMap, DepthError> {
        let mut input = std::mem::take(&mut self.input);
        self.pre.run(frame, &mut input);
        let raw = self.infer(&input);
        self.input = input;
        let mut values = raw?;
        if self.card.output.meaning == OutputMeaning::InverseDepth {
            for v in &mut values {
                *v = 1.0 / v.max(1e-6);
            }
        }
        for v in &mut values {
            if !v.is_finite() {
                *v = f32::NAN;
            }
        }
        let (w, h) = self.card.size();
        let (fw, fh) = (frame.width as usize, frame.height as usize);
        Ok(DepthMap {
            width: frame.width,
            height: frame.height,
            values: to_frame(&values, w, h, fw, fh),
            kind: DepthKind::Relative,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_taps_identity_and_halving() {
        let id = bilinear_taps(4, 4);
        assert!(id
            .iter()
            .enumerate()
            .all(|(i, &(a, _, f))| a == i && f == 0.0));
        let half = bilinear_taps(4, 2);
        assert_eq!((half[0].0, half[0].1), (0, 1));
        assert!((half[0].2 - 0.5).abs() < 1e-6);
    }

    #[test]
    fn crop_maps_back_with_nan_outside() {
        let v: Vec<f32> = (0..4).map(|i| i as f32).collect();
        let out = to_frame(&v, 2, 2, 4, 2);
        assert!(out[0].is_nan() && out[3].is_nan() && out[4].is_nan());
        assert_eq!(out[1], 0.0);
        assert_eq!(out[6], 3.0);
    }

    #[test]
    fn missing_model_is_one_error_naming_the_file() {
        let e = VdenEstimator::load(&VdenConfig::new("/nonexistent/vden.onnx")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/vden.onnx"), "{e}");
    }

    #[test]
    fn shape_agreement_allows_dynamic_dims() {
        assert!(shape_agrees(&[-1, 3, 128, 128], &[1, 3, 128, 128]));
        assert!(!shape_agrees(&[1, 3, 64, 64], &[1, 3, 128, 128]));
        assert!(!shape_agrees(&[1, 3, 128], &[1, 3, 128, 128]));
    }
}
