//! The CPU backend: tract runs the exported ONNX graph, its matrix products spread over threads,
//! after exact rewrites that make it cheaper ([`rewrite`]).

mod direct_conv;
mod direct_conv_kernel;
mod direct_regression;
mod graph;
pub mod isa;
mod patterns;
mod phases;
pub mod rewrite;
mod schedule;
mod winograd;

use super::{Backend, NetworkOutput};
pub use isa::Isa;
pub use winograd::Tiles;
pub use super::precision::{self, Precision};
use crate::error::{Error, Result};
use crate::model::Model;
use crate::preprocess::NetworkInput;
use std::sync::Arc;
use tract_linalg::multithread::Executor;
use tract_onnx::prelude::*;

/// The tract release this backend is built against (pinned in Cargo.toml).
const TRACT_VERSION: &str = "0.23.10";

pub struct TractBackend {
    plan: Arc<TypedRunnableModel>,
    threads: usize,
    /// Graph input order, as indices into [top, bottom, polar].
    order: [usize; 3],
    outputs: [usize; 2],
    height: usize,
    width: usize,
    rewrites: Vec<String>,
    /// The instruction set of sd360's kernels in the graph (`None`: tract's convolutions).
    kernel: Option<Isa>,
    winograd: Option<Tiles>,
    precision: Precision,
}

/// One node's share of a profiled run.
#[derive(Debug, Clone)]
pub struct NodeTime {
    /// tract's operator name after optimisation (for example `Conv`, `EinSum`, `Softmax`).
    pub op: String,
    /// The node's name, derived from the ONNX node it came from.
    pub name: String,
    /// What the operator says of itself (channels, kernel, algorithm), for the slowest nodes.
    pub detail: String,
    pub seconds: f64,
    /// Bytes of the tensors the node produced.
    pub output_bytes: u64,
    /// Bytes of all tensors alive while the node ran: its inputs, its outputs and every earlier
    /// output still waiting for a later node (tract frees a value after its last use). Scratch
    /// space inside an operator is not counted, and a reshape that reuses its input's buffer is
    /// counted twice: a bound on where the memory goes, not a measurement.
    pub live_bytes: u64,
    /// The most heap bytes allocated at once while the node ran, scratch included, where the
    /// caller measures its heap (see [`TractBackend::profile_with_heap`]).
    pub heap_peak_bytes: Option<u64>,
}

/// How the CPU backend is set up.
#[derive(Debug, Clone)]
pub struct TractOptions {
    /// Worker threads; 0 means one per core.
    pub threads: usize,
    /// Apply the exact graph rewrites of [`rewrite`] (on by default; off for parity checks and
    /// for benchmarking the plain export).
    pub rewrite: bool,
    /// Run convolutions and the regression on sd360's own kernels, on this instruction set
    /// (the CPU must have it). Default: the best this CPU has, AVX-512 or AVX2; `None` (the
    /// default on other CPUs): tract's convolutions, also to compare with them.
    pub kernel: Option<Isa>,
    /// With `kernel` and `winograd`: the Winograd products in bf16 (the CPU needs AVX512-BF16;
    /// fp32 by default).
    pub precision: Precision,
    /// With `kernel`: the stride-1 3x3(x3) convolutions as Winograd convolutions with these tiles
    /// (by default [`Tiles::Chosen`]; `None` to compare with the direct kernel).
    pub winograd: Option<Tiles>,
}

/// Whether this CPU runs the bf16 Winograd products: AVX512-BF16, and the AVX-512 kernel that
/// uses it (the default kernel here).
pub fn bf16_available() -> bool {
    precision::bf16_units() && Isa::detect() == Isa::Avx512
}

impl Default for TractOptions {
    fn default() -> Self {
        Self { threads: 0, rewrite: true, kernel: Some(Isa::detect()).filter(|i| i.is_vector()), winograd: Some(Tiles::Chosen), precision: Precision::Fp32 }
    }
}

impl TractBackend {
    /// Optimises the graph for the model's fixed input size. `threads` = 0 means one per core.
    pub fn new(model: &Model, threads: usize) -> Result<Self> {
        Self::with_options(model, &TractOptions { threads, ..Default::default() })
    }

    pub fn with_options(model: &Model, options: &TractOptions) -> Result<Self> {
        let fail = |what: &str, e: TractError| Error::data(&model.source, format!("{what}: {e:#}"));
        let threads = if options.threads == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            options.threads
        };
        let (h, w) = (model.info.input_height, model.info.input_width);
        let mut onnx = tract_onnx::onnx();
        direct_conv::register(&mut onnx);
        schedule::register(&mut onnx);
        direct_regression::register(&mut onnx);
        let mut proto = onnx
            .proto_model_for_read(&mut &model.bytes[..])
            .map_err(|e| fail("cannot read the ONNX graph", e))?;
        let rewrites = if options.rewrite {
            if let Some(isa) = options.kernel {
                isa.require().map_err(|m| Error::Invalid(format!("sd360's {isa} kernel: {m}")))?;
            }
            if options.precision == Precision::Bf16 && !(options.winograd.is_some() && options.kernel == Some(Isa::Avx512) && precision::bf16_units()) {
                return Err(Error::Invalid(format!(
                    "bf16 products run in sd360's AVX-512 Winograd kernel on a CPU with AVX512-BF16 ({})",
                    if precision::bf16_units() { "asked for with another kernel" } else { "this CPU has none" }
                )));
            }
            rewrite::apply(&mut proto, options.kernel, options.winograd, options.precision).map_err(|m| Error::data(&model.source, format!("graph rewrite: {m}")))?
        } else {
            Vec::new()
        };
        let mut graph = onnx
            .model_for_proto_model(&proto)
            .map_err(|e| fail("cannot load the ONNX graph", e))?;
        let names: Vec<String> = graph
            .input_outlets()
            .map_err(|e| fail("graph inputs", e))?
            .iter()
            .map(|o| graph.node(o.node).name.clone())
            .collect();
        let order = index_of(&names, &["top", "bottom", "polar"])
            .map_err(|m| Error::data(&model.source, format!("graph inputs {names:?}: {m}")))?;
        for (slot, &which) in order.iter().enumerate() {
            let channels = if which == 2 { 1 } else { 3 };
            graph = graph
                .with_input_fact(slot, f32::fact([1, channels, h, w]).into())
                .map_err(|e| fail("input shape", e))?;
        }
        let out_names: Vec<String> = graph
            .output_outlets()
            .map_err(|e| fail("graph outputs", e))?
            .iter()
            .map(|o| graph.outlet_label(*o).map(str::to_owned).unwrap_or_else(|| graph.node(o.node).name.clone()))
            .collect();
        let outputs = index_of(&out_names, &["disparity", "cost"])
            .map_err(|m| Error::data(&model.source, format!("graph outputs {out_names:?}: {m}")))?;
        let outputs = [
            outputs.iter().position(|&k| k == 0).unwrap(),
            outputs.iter().position(|&k| k == 1).unwrap(),
        ];
        let run_options = RunOptions {
            executor: (threads > 1).then(|| Executor::multithread(threads)),
            ..Default::default()
        };
        let plan = graph
            .into_optimized()
            .map_err(|e| fail("cannot optimise the graph", e))?
            .into_runnable_with_options(&run_options)
            .map_err(|e| fail("cannot plan the graph", e))?;
        let kernel = options.kernel.filter(|_| options.rewrite);
        let winograd = options.winograd.filter(|_| kernel.is_some());
        let precision = if winograd.is_some() { options.precision } else { Precision::Fp32 };
        Ok(Self { plan, threads, order: order.try_into().unwrap(), outputs, height: h, width: w, rewrites, kernel, winograd, precision })
    }

    fn inputs(&self, input: &NetworkInput) -> Result<TVec<TValue>> {
        if (input.height, input.width) != (self.height, self.width) {
            return Err(Error::Invalid(format!(
                "network input is {}x{}, the graph takes {}x{}",
                input.width, input.height, self.width, self.height
            )));
        }
        let (h, w) = (self.height, self.width);
        let tensor = |data: &[f32], c: usize| {
            tract_ndarray::Array4::from_shape_vec((1, c, h, w), data.to_vec())
                .map(|a| a.into_tensor().into_tvalue())
                .map_err(|e| Error::Invalid(format!("input tensor: {e}")))
        };
        let by_role = [tensor(&input.top, 3)?, tensor(&input.bottom, 3)?, tensor(&input.polar, 1)?];
        Ok(self.order.iter().map(|&k| by_role[k].clone()).collect())
    }

    /// Runs once, timing every node of the optimised plan: where the time goes (bench --profile).
    pub fn profile(&self, input: &NetworkInput) -> Result<Vec<NodeTime>> {
        self.profile_with_heap(input, None)
    }

    /// [`Self::profile`], and where the caller counts its allocations, the heap's peak during
    /// each node: `take_peak` returns the most bytes allocated at once since its previous call.
    pub fn profile_with_heap(&self, input: &NetworkInput, take_peak: Option<&dyn Fn() -> u64>) -> Result<Vec<NodeTime>> {
        let inputs = self.inputs(input)?;
        let mut state = TypedSimpleState::new(&self.plan)
            .map_err(|e| Error::Invalid(format!("tract state: {e:#}")))?;
        // The last node (in execution order) that reads each node's outputs.
        let model = self.plan.model();
        let order = self.plan.order_without_consts();
        let mut last_use = vec![usize::MAX; model.nodes().len()];
        for (step, &id) in order.iter().enumerate() {
            for i in &model.node(id).inputs {
                last_use[i.node] = step;
            }
        }
        for o in model.output_outlets().map_err(|e| Error::Invalid(format!("tract outputs: {e:#}")))? {
            last_use[o.node] = usize::MAX - 1; // kept to the end
        }
        // An exotic output (a lazy im2col's view of its padded input) holds its inputs alive.
        for &id in order.iter().rev() {
            let node = model.node(id);
            if node.outputs.iter().any(|o| o.fact.exotic_fact.is_some()) {
                for i in &node.inputs {
                    last_use[i.node] = last_use[i.node].max(last_use[id]);
                }
            }
        }
        let mut times = Vec::new();
        let mut alive: Vec<(usize, u64)> = Vec::new(); // (node id, bytes) of outputs not yet freed
        let mut step = 0;
        state
            .run_plan_with_eval(inputs, |ctx, op_state, node, values| {
                if let Some(restart) = take_peak {
                    restart(); // the node's window starts here
                }
                let start = std::time::Instant::now();
                let out = tract_onnx::tract_core::plan::eval(ctx, op_state, node, values);
                let seconds = start.elapsed().as_secs_f64();
                let heap_peak_bytes = take_peak.map(|f| f());
                let output_bytes = out.as_ref().map_or(0, |o| o.iter().map(|t| t.volume() as u64 * t.datum_type().size_of() as u64).sum());
                alive.push((node.id, output_bytes));
                let live_bytes = alive.iter().map(|a| a.1).sum();
                let detail = node.op().info().map(|v| v.join("; ")).unwrap_or_default();
                times.push(NodeTime { op: node.op().name().to_string(), name: node.name.clone(), detail, seconds, output_bytes, live_bytes, heap_peak_bytes });
                alive.retain(|&(id, _)| last_use[id] > step && last_use[id] != usize::MAX);
                step += 1;
                out
            })
            .map_err(|e| Error::Invalid(format!("tract failed to run the model: {e:#}")))?;
        Ok(times)
    }

    /// One line per graph rewrite applied.
    pub fn rewrites(&self) -> &[String] {
        &self.rewrites
    }
}

/// For each of `names` (in graph order), its index among `wanted`; every wanted name must appear.
fn index_of(names: &[String], wanted: &[&str]) -> std::result::Result<Vec<usize>, String> {
    let idx: Vec<usize> = names
        .iter()
        .map(|n| wanted.iter().position(|w| w == n).ok_or_else(|| format!("unexpected {n:?}")))
        .collect::<std::result::Result<_, _>>()?;
    let mut sorted = idx.clone();
    sorted.sort_unstable();
    if sorted != (0..wanted.len()).collect::<Vec<_>>() {
        return Err(format!("expected exactly {wanted:?}"));
    }
    Ok(idx)
}

impl Backend for TractBackend {
    fn describe(&self) -> String {
        let rewrites = match self.rewrites.len() {
            0 => "plain graph".to_string(),
            1 => "1 exact graph rewrite".to_string(),
            n => format!("{n} exact graph rewrites"),
        };
        let kernels = self.kernel.map_or_else(|| "tract's convolutions".to_string(), |isa| format!("sd360's {isa} kernels"));
        let kernels = match self.winograd {
            None => kernels,
            Some(tiles) => format!("{kernels}, {} where it applies", tiles.describe(self.precision)),
        };
        format!("tract {TRACT_VERSION} on the CPU, {} threads, {rewrites}, {kernels}", self.threads)
    }

    fn run(&mut self, input: &NetworkInput) -> Result<NetworkOutput> {
        let inputs = self.inputs(input)?;
        let out = self
            .plan
            .run(inputs)
            .map_err(|e| Error::Invalid(format!("tract failed to run the model: {e:#}")))?;
        let take = |i: usize| -> Result<Vec<f32>> {
            let view = out[i]
                .to_plain_array_view::<f32>()
                .map_err(|e| Error::Invalid(format!("model output {i}: {e}")))?;
            Ok(view.iter().copied().collect())
        };
        Ok(NetworkOutput { disparity: take(self.outputs[0])?, cost: take(self.outputs[1])? })
    }
}
