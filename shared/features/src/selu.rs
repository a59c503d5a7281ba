//! SELU for ONNX Runtime's CPU provider, as a custom kernel that replaces the built-in one.
//!
//! ALIKED (and the SCR encoder, its backbone) applies SELU after nearly every convolution:
//! 15 activations over 33 M values at 640x480. ONNX Runtime's own Selu kernel evaluates
//! `exp` one value at a time and took 29-31 % of the dense graph there (its profiler, 2
//! threads, `tools/ort_op_profile.py`); this one is one branch-free loop, which the compiler
//! vectorises (AVX2 + FMA through pulp's runtime dispatch). Same formula, same constants:
//! results agree with the built-in kernel to a few float ulps (tests below).

use ort::operator::{BoxedKernel, ComputeContext, KernelContext, Operator, OperatorDomain, OperatorInput, OperatorOutput, ShapeInferenceContext};
use std::sync::atomic::{AtomicUsize, Ordering};

use ort::value::{SymbolicDimensions, TensorElementType, ValueType};

/// Names for the unknown dimensions passed on by shape inference, unique in the process.
static UNKNOWN_DIMS: AtomicUsize = AtomicUsize::new(0);

/// torch.nn.SELU's and ONNX's default constants.
const ALPHA: f32 = 1.673_263_2;
const GAMMA: f32 = 1.050_701;

/// e^x for x <= 0 (x > 0 is evaluated as 0: the caller does not use it there); Cephes'
/// single-precision polynomial after reduction by ln 2. Below -87 it returns e^-87 (1.6e-38),
/// which e^x - 1 cannot tell from 0.
#[inline(always)]
fn exp_nonpositive(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // 1.5 * 2^23: adding it rounds to the nearest integer k and leaves k in the low mantissa
    // bits (no libm call and no float-to-int conversion, so the loop stays vectorised).
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 0.0);
    let t = x * LOG2E + ROUND;
    let k = t - ROUND;
    let r = x - k * LN2_HI - k * LN2_LO;
    let p = 1.987_569_1e-4;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 0.5;
    let y = p * r * r + r + 1.0;
    // 2^k from its exponent bits: k + 127 is t's bits less ROUND's, plus 127 (k is in [-126, 0]).
    let biased = t.to_bits().wrapping_sub(ROUND.to_bits()).wrapping_add(127);
    y * f32::from_bits(biased << 23)
}

/// `gamma * (x > 0 ? x : alpha * (e^x - 1))` over `x` into `y`, compiled for the widest
/// vector instructions this CPU has (pulp's runtime dispatch: AVX2 + FMA doubles the speed
/// of the SSE2 baseline).
pub fn selu(x: &[f32], y: &mut [f32], alpha: f32, gamma: f32) {
    pulp::Arch::new().dispatch(
        #[inline(always)]
        || {
            for (yo, &xi) in y.iter_mut().zip(x) {
                let negative = alpha * (exp_nonpositive(xi) - 1.0);
                *yo = gamma * if xi > 0.0 { xi } else { negative };
            }
        },
    )
}

/// The ONNX `Selu` operator (default domain), run by [`selu`] on the calling thread: splitting
/// a tensor over threads made ~10 heap allocations per call (spawns, the split lists), and the
/// live SCR path keeps its allocations per frame fixed and few. One AVX2 thread is already
/// faster than ONNX Runtime's kernel on two.
struct SeluOperator;

impl Operator for SeluOperator {
    type Kernel<'attr> = BoxedKernel<'attr>;

    fn name(&self) -> &str {
        "Selu"
    }

    fn inputs(&self) -> impl IntoIterator<Item = OperatorInput> {
        [OperatorInput::required(TensorElementType::Float32)]
    }

    fn outputs(&self) -> impl IntoIterator<Item = OperatorOutput> {
        [OperatorOutput::required(TensorElementType::Float32)]
    }

    /// The output has the input's type and shape: without this, the graph after each SELU
    /// loses its static shapes, and with them ONNX Runtime's blocked layout for the pooling.
    fn infer_shape(&self, ctx: &mut ShapeInferenceContext) -> ort::Result<()> {
        let input = ctx.inputs().into_iter().next().ok_or_else(|| ort::Error::new("Selu: no input"))?;
        let ValueType::Tensor { ty, shape, dimension_symbols } = input else {
            return Err(ort::Error::new("Selu: the input is not a tensor"));
        };
        // An unknown dimension comes back as -1 with no name, and would be read as the
        // value -1: it is passed on under a name of its own, as "unknown" (a shared name would
        // claim two dimensions equal).
        let symbols: Vec<String> = dimension_symbols
            .iter()
            .zip(shape.iter())
            .map(|(name, &d)| if d < 0 && name.is_empty() { format!("plumb_selu_{}", UNKNOWN_DIMS.fetch_add(1, Ordering::Relaxed)) } else { name.to_string() })
            .collect();
        ctx.set_output(0, &ValueType::Tensor { ty, shape, dimension_symbols: SymbolicDimensions::new(symbols) })
    }

    fn create_kernel<'attr>(&self, info: &KernelContext<'attr>) -> ort::Result<Self::Kernel<'attr>> {
        let alpha = info.get::<f32>("alpha").unwrap_or(ALPHA);
        let gamma = info.get::<f32>("gamma").unwrap_or(GAMMA);
        Ok(Box::new(move |ctx: &ComputeContext| {
            let input = ctx.input(0)?.ok_or_else(|| ort::Error::new("Selu: no input"))?;
            let (shape, x) = input.try_extract_tensor::<f32>()?;
            let mut output = ctx.output(0, shape.clone())?.ok_or_else(|| ort::Error::new("Selu: no output"))?;
            let (_, y) = output.try_extract_tensor_mut::<f32>()?;
            selu(x, y, alpha, gamma);
            Ok(())
        }))
    }
}

/// The default-domain operators plumb runs itself.
pub(crate) fn operators() -> ort::Result<OperatorDomain> {
    OperatorDomain::new("")?.add(SeluOperator)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reference(x: f32) -> f32 {
        let x = x as f64;
        (GAMMA as f64 * if x > 0.0 { x } else { ALPHA as f64 * (x.exp() - 1.0) }) as f32
    }

    #[test]
    fn selu_matches_the_formula_in_double_precision_everywhere() {
        let xs: Vec<f32> = (-200_000..200_000).map(|i| i as f32 * 1e-4).chain([-1e30, -88.5, -87.0, -1e-30, 0.0, 1e-30, 3e38]).collect();
        let mut y = vec![0.0; xs.len()];
        selu(&xs, &mut y, ALPHA, GAMMA);
        for (&x, &v) in xs.iter().zip(&y) {
            let r = reference(x);
            assert!((v - r).abs() <= 4.0 * f32::EPSILON * r.abs().max(1.0), "selu({x}) = {v}, expected {r}");
        }
    }
}
