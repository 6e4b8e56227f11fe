//! Command-line flags (clap). Only parsing lives here; `commands` turns them into work.

use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;

#[derive(Debug, Parser)]
#[command(
    name = "sd360",
    version,
    about = "360° stereo depth from a top and a bottom equirectangular camera",
    long_about = "360° stereo depth from a top and a bottom equirectangular camera (after 360SD-Net).\n\n\
Units: disparity in degrees (θ_bottom − θ_top), depth in metres along the top camera's ray,\n\
0 = invalid in every file. Output formats are chosen by extension: .exr (float32, channel Y),\n\
.png (16-bit: depth in mm, disparity × 256), .npy (float32)."
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Estimate depth from a top and a bottom equirectangular image (one pair, or two directories).
    #[command(after_help = "Examples:\n  sd360 infer top.png bottom.png -o depth.exr\n  \
sd360 infer top.png bottom.png -o depth.png --disparity disp.npy --ply cloud.ply --preview depth_preview.png\n  \
sd360 infer --top-dir up/ --bottom-dir down/ --out-dir out/ --outputs depth,preview,ply\n  \
sd360 infer top.jpg bottom.jpg --method sgm -o depth.exr --confidence confidence.png\n  \
sd360 infer top.jpg bottom.jpg --method fused -o depth.exr\n\n\
Without --model the default model built into the binary runs. Inputs of any 2:1 size are resized\n\
to the model's size and the result back; disparity in degrees does not depend on resolution.")]
    Infer(InferArgs),
    /// Estimate a rig (how the bottom camera is turned against the top one) from its own pairs.
    #[command(after_help = "Examples:\n  sd360 align top.jpg bottom.jpg -o rig.json\n  \
sd360 align a_top.jpg a_bottom.jpg b_top.jpg b_bottom.jpg -o rig.json --baseline 0.191\n  \
sd360 align --top-dir up/ --bottom-dir down/ -o rig.json\n  \
sd360 infer top.jpg bottom.jpg --rig rig.json -o depth.exr\n\n\
Pairs of one rig taken in textured places (floor and ceiling in view) give the best estimate;\n\
more pairs make it better. The rotation is found with the baseline on the top camera's vertical\n\
axis: the top camera is taken as level on the bar, the bottom one is brought onto it. The turn\n\
about the vertical may be anything; tilts up to about 2° are searched.")]
    Align(AlignArgs),
    /// Fit a model to your own rig from its unlabeled pairs (self-supervised fine-tuning).
    #[command(after_help = "Examples:\n  sd360 adapt --top-dir up/ --bottom-dir down/ -o my-rig.onnx\n  \
sd360 adapt --top-dir up/ --bottom-dir down/ -o my-rig.onnx --steps 1000 --baseline 0.191\n  \
sd360 infer top.jpg bottom.jpg --model my-rig.onnx -o depth.exr\n\n\
No depth is needed: the bottom image warped by the predicted disparity must reproduce the top one\n\
(SSIM + L1, masked where it cannot: occlusions, sources outside the image, textureless areas),\n\
with a pull toward the starting model where the images say nothing. A tenth of the pairs is held\n\
back and the photometric ratio on them is reported before and after. Runs the Python trainer\n\
(python-export/, PyTorch); the run folder (default: OUTPUT's name + .adapt) resumes.")]
    Adapt(AdaptArgs),
    /// Render a synthetic top-bottom 360° stereo dataset (rooms) with exact ground truth.
    Synth(crate::synth::SynthArgs),
    /// Convert a disparity map (degrees) into depth (metres) by the paper's Eq. 1.
    #[command(after_help = "Examples:\n  sd360 depth disp.npy -o depth.exr\n  \
sd360 depth disp.exr -o depth.png --baseline 0.25 --preview depth_preview.png")]
    Depth(DepthArgs),
    /// Turn a depth map (+ the top colour image) into a PLY point cloud in the top camera's frame.
    #[command(after_help = "Examples:\n  sd360 pointcloud depth.exr --color top.png -o cloud.ply\n  \
sd360 pointcloud depth.npy -o cloud.ply --ascii --max-range 10 --pole-crop 0.05")]
    Pointcloud(PointcloudArgs),
    /// Measure a model on a dataset split with the paper's metrics, as the Python trainer validates.
    #[command(after_help = "Examples:\n  sd360 eval --data data/synth --split test --report report.json\n  \
sd360 eval --data data/synth/val --model my.onnx --limit 50 --csv per_image.csv --error-maps errors/\n\n\
The dataset is in the paper's layout: <DATA>/<SPLIT>/image_up/<n>.png, image_down/<n>.png,\n\
disp_up/<n>.npy (float disparity in degrees of the top view, 0 = invalid); DATA may be the split\n\
folder itself. A split may have valid_up/<n>.png masks (8-bit grey, 255 = valid; then one for\n\
every sample), as sd360 synth's photographic splits do, so that sky at disparity 0 counts.\n\
Metrics (SPEC section 5): disparity MAE/RMSE in degrees over 0 < gt < 68 (with masks: masked\n\
pixels with 0 <= gt < 68), depth MAE/RMSE in metres (Eq. 1, the model's baseline) over positive gt\n\
depth (and masked) with round(0.05 H) rows dropped at each pole; overall figures are means of the\n\
per-image figures. They are computed at the model's trained size (other sizes are resized, ground\n\
truth and masks by nearest neighbour), with the model's wrap padding: the numbers of\n\
`python -m sd360_torch eval` and of the trainer's validation for the same weights (fp32).")]
    Eval(EvalArgs),
    /// Time inference per pair (network and whole pipeline) against PyTorch and onnxruntime.
    #[command(after_help = "Examples:\n  sd360 bench\n  \
sd360 bench --sizes 256 --runs 5 --json bench.json\n  \
sd360 bench --model tests/fixtures/tiny.onnx --no-python --backends cpu\n\n\
The full paper model with seeded random weights (BatchNorm statistics tamed so the softmax is\n\
not saturated) is exported at each size by python-export (`python -m sd360_torch bench`) into\n\
target/bench/ and reused. Every engine x size runs in its own child process: warm-up runs, then\n\
timed runs (median, min-max) and that process's peak resident memory (VmHWM). Our backends are\n\
timed on the network alone (a prepared input) and on the whole estimate (pre- and\n\
post-processing included); PyTorch fp32, PyTorch bf16 autocast and onnxruntime on the same\n\
graph. Ratios are against PyTorch fp32 of the same size, measured in the same run.")]
    Bench(BenchArgs),
    /// One backend on one model for `sd360 bench` (internal): JSON on stdout.
    #[command(hide = true)]
    BenchWorker(BenchWorkerArgs),
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Dataset root holding <SPLIT>/image_up, image_down, disp_up (or the split folder itself).
    #[arg(long)]
    pub data: PathBuf,
    /// Split to evaluate [default: test, or the split folder given as --data].
    #[arg(long)]
    pub split: Option<String>,
    #[command(flatten)]
    pub run: RunArgs,
    /// Only the first N images (in the trainer's order: numeric names numerically).
    #[arg(long)]
    pub limit: Option<usize>,
    /// JSON report: per image, overall, model, settings, backend, timing, provenance.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Per-image metrics as CSV.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Folder for per-image |pred − gt| disparity maps, <name>.disp_error.png (created if needed).
    #[arg(long)]
    pub error_maps: Option<PathBuf>,
    /// Top of the error maps' fixed colour scale, degrees: turbo from 0 (blue) to this and above
    /// (red); pixels without valid ground truth are black.
    #[arg(long, default_value_t = 5.0)]
    pub error_max: f32,
    /// Print one line per image (by default only when there are at most 20).
    #[arg(long)]
    pub per_image: bool,
    /// With a method that gives a confidence (sgm, fused): also report the metrics over the pixels of at
    /// least this confidence, and the fraction kept.
    #[arg(long, default_value_t = 0.5)]
    pub min_confidence: f32,
    /// A rig file (`sd360 align`): each pair is turned onto the rig's axis before depth is
    /// estimated, and the estimate back into the top camera's frame of the ground truth. `auto`:
    /// each pair aligned by the rig found in that pair alone.
    #[arg(long)]
    pub rig: Option<PathBuf>,
}

/// How a model is loaded and run; shared by `infer` and `eval` so both run a model the same way.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// How depth is estimated: the network (a trained model), semi-global matching along the
    /// columns (no weights, no training domain, about 20x faster on the CPU; weaker on plain
    /// surfaces, noisy images and misaligned rigs), or both fused.
    #[arg(long, value_enum, default_value_t = MethodArg::Network)]
    pub method: MethodArg,
    #[command(flatten)]
    pub sgm: SgmArgs,
    /// Model file exported by python-export (default: the model built into the binary).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Camera baseline in metres, for depth (default: the model's).
    #[arg(long, value_parser = baseline)]
    pub baseline: Option<f64>,
    /// Where the network runs: auto = our GPU kernels on a hardware GPU, else the CPU.
    #[arg(long, value_enum, default_value_t = BackendArg::Auto)]
    pub backend: BackendArg,
    /// Number format of the CPU's Winograd products: fp32, or bf16 with fp32 sums on the 2-D
    /// layers, where it is the faster (CPUs with AVX512-BF16: the network about 0.8x fp32's
    /// time; the 3-D layers stay on fp32 F(4, 3), faster there). auto = bf16 for the built-in model on
    /// such CPUs (measured within our accuracy bar, see the README), fp32 for model files.
    #[arg(long, value_enum, default_value_t = PrecisionArg::Auto)]
    pub precision: PrecisionArg,
    /// CPU threads (0 = one per core).
    #[arg(long, default_value_t = 0, value_parser = threads)]
    pub threads: usize,
    /// Do not wrap the image around at its left/right edges (repeat the border columns instead;
    /// the trainer has no such mode).
    #[arg(long)]
    pub no_wrap: bool,
    /// Largest input image, pixels (larger ones are refused before decoding, with what they
    /// would take).
    #[arg(long, default_value_t = sd360_core::io::limits::DEFAULT_MAX_PIXELS, value_parser = clap::value_parser!(u64).range(1..))]
    pub max_pixels: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MethodArg {
    /// The learned model (--model, or the one built in).
    Network,
    /// Semi-global matching: census costs, 8 wrapping paths, a top-bottom consistency check.
    Sgm,
    /// Both: the matcher's disparity where its confidence is at least 0.5, the network's
    /// elsewhere (better than either on images unlike the network's training renders).
    Fused,
}

/// Semi-global matching's settings (with --method sgm or fused); unset ones keep the library's defaults.
#[derive(Debug, Args)]
pub struct SgmArgs {
    /// Largest disparity searched, degrees [default: 68].
    #[arg(long, value_name = "DEG")]
    pub sgm_max_disparity: Option<f64>,
    /// Inputs taller than this are matched at this height and the result resized back
    /// [default: 512].
    #[arg(long, value_name = "ROWS")]
    pub sgm_rows: Option<usize>,
    /// From this matching height on, a second pass at half the height checks the matches and
    /// replaces those it does not confirm; 0 matches at one height [default: 512].
    #[arg(long, value_name = "ROWS")]
    pub sgm_coarse_from: Option<usize>,
    /// Penalty for a one-level disparity change between neighbours, census bits [default: 10].
    #[arg(long, value_name = "BITS")]
    pub sgm_p1: Option<u16>,
    /// Penalty for larger jumps, census bits, lowered across image edges [default: 120].
    #[arg(long, value_name = "BITS")]
    pub sgm_p2: Option<u16>,
    /// Aggregation paths, 4 or 8 [default: 8].
    #[arg(long, value_name = "N", value_parser = clap::builder::PossibleValuesParser::new(["4", "8"]))]
    pub sgm_paths: Option<String>,
    /// Reach of the edge-aware propagation of confident matches over the map as planes,
    /// degrees; 0 keeps the matches as they come out of the checks and the fill [default: 60].
    #[arg(long, value_name = "DEG")]
    pub sgm_propagation: Option<f64>,
}

#[derive(Debug, Args)]
pub struct InferArgs {
    /// Top camera image (PNG or JPEG, 2:1); the reference view of every output.
    #[arg(required_unless_present = "top_dir")]
    pub top: Option<PathBuf>,
    /// Bottom camera image, the same size as the top one.
    #[arg(required_unless_present = "top_dir")]
    pub bottom: Option<PathBuf>,
    /// Depth output (.exr, .png in mm, .npy).
    #[arg(short, long, conflicts_with = "top_dir")]
    pub output: Option<PathBuf>,
    /// Disparity output in degrees (.exr, .png × 256, .npy).
    #[arg(long, conflicts_with = "top_dir")]
    pub disparity: Option<PathBuf>,
    /// Coloured point cloud (.ply) in the top camera's frame.
    #[arg(long, conflicts_with = "top_dir")]
    pub ply: Option<PathBuf>,
    /// Colour-mapped depth preview (.png, near = warm).
    #[arg(long, conflicts_with = "top_dir")]
    pub preview: Option<PathBuf>,
    /// Print each pair's photometric ratio (SPEC section 5: the bottom image warped into the
    /// top view by the disparity, grey L1 over the error at zero disparity; lower explains
    /// more) and the best constant disparity's, a sanity check for pairs without ground truth.
    #[arg(long)]
    pub photometric: bool,
    /// Confidence map, 0 (a guess) to 1 (.exr, .png × 65535, .npy); --method sgm or fused
    /// (the matcher's).
    #[arg(long, conflicts_with = "top_dir")]
    pub confidence: Option<PathBuf>,

    /// Directory of top images; pairs are matched by file name in --bottom-dir.
    #[arg(long, requires_all = ["bottom_dir", "out_dir"], conflicts_with_all = ["top", "bottom"])]
    pub top_dir: Option<PathBuf>,
    /// Directory of bottom images.
    #[arg(long)]
    pub bottom_dir: Option<PathBuf>,
    /// Directory for the outputs, named <stem>.<output>.<ext>.
    #[arg(long)]
    pub out_dir: Option<PathBuf>,
    /// Outputs per pair in directory mode.
    #[arg(long, value_delimiter = ',', default_values = ["depth", "preview"])]
    pub outputs: Vec<OutputKind>,
    /// Map format in directory mode.
    #[arg(long, default_value = "exr")]
    pub format: MapFormat,
    /// Directory mode: leave out pairs whose outputs are all there already (to resume a run that
    /// was stopped).
    #[arg(long, requires = "top_dir")]
    pub skip_existing: bool,

    #[command(flatten)]
    pub run: RunArgs,
    /// A rig file (`sd360 align`): both images are turned onto the rig's common axis before
    /// depth is estimated; its baseline is used unless --baseline is given. `auto`: each pair is
    /// aligned by the rig found in that pair alone (used as it is where none is found).
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// With --rig, the frame of the outputs: the top camera's own pixels (the input's), or the
    /// rig's (the aligned view: the vertical axis along the baseline).
    #[arg(long, value_enum, default_value_t = FrameArg::Top, requires = "rig")]
    pub frame: FrameArg,
    /// Points farther than this are left out of point clouds, metres.
    #[arg(long, default_value_t = 50.0, value_parser = positive_metres)]
    pub max_range: f32,
    /// Fraction of rows left out of point clouds at each pole.
    #[arg(long, default_value_t = 0.05, value_parser = pole_fraction)]
    pub pole_crop: f32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FramesArg {
    Optical,
    Sd360,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FrameArg {
    /// The top camera's own frame: outputs line up with the top input image.
    Top,
    /// The rig frame: outputs line up with the top image turned onto the rig axis.
    Rig,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OutputKind {
    Depth,
    Disparity,
    Preview,
    Ply,
    /// --method sgm or fused only.
    Confidence,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum MapFormat {
    Exr,
    Png,
    Npy,
}

impl MapFormat {
    pub fn extension(self) -> &'static str {
        match self {
            MapFormat::Exr => "exr",
            MapFormat::Png => "png",
            MapFormat::Npy => "npy",
        }
    }
}

#[derive(Debug, Args)]
pub struct AdaptArgs {
    /// Folder of top images (PNG or JPEG, 2:1).
    #[arg(long)]
    pub top_dir: PathBuf,
    /// Folder of bottom images, with the top images' names.
    #[arg(long)]
    pub bottom_dir: PathBuf,
    /// The adapted model to write (.onnx).
    #[arg(short, long)]
    pub output: PathBuf,
    /// The model to start from (default: the one built in).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Optimiser steps in all (a resumed run continues up to this many).
    #[arg(long, default_value_t = 300, value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    pub steps: u64,
    /// Distance between the camera centres, metres, recorded in the adapted model.
    #[arg(long, value_parser = baseline)]
    pub baseline: Option<f64>,
    /// Learning rate (Adam).
    #[arg(long, default_value_t = 2e-5, value_parser = learning_rate)]
    pub lr: f64,
    /// Pairs per step.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u64).range(1..=256))]
    pub batch_size: u64,
    /// Columns of the random full-height crops each step trains on (0: whole images).
    #[arg(long, default_value_t = 256)]
    pub crop_width: u64,
    /// Where checkpoints and the log go (default: OUTPUT without .onnx, plus .adapt).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// The Python with torch and sd360_torch (default: $SD360_PYTHON, the checkout's .venv, python3).
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// CPU threads for PyTorch (default: all).
    #[arg(long, value_parser = threads)]
    pub threads: Option<usize>,
    /// Also pull the model toward the confident matches of the training-free matcher
    /// (`infer --method sgm --rig auto` on the pairs first, kept in the run folder).
    #[arg(long)]
    pub matcher: bool,
    /// Labelled pairs that hold the model to what it knew: an `sd360 synth` dataset folder (its
    /// train split), or `auto` to render 200 procedural rooms at the model's size into the run
    /// folder first.
    #[arg(long, value_name = "DIR|auto")]
    pub labelled: Option<PathBuf>,
    /// Run the network in bfloat16 (about twice as fast on CPUs with AVX512-BF16 or AMX, and on
    /// GPUs; slower elsewhere).
    #[arg(long)]
    pub bf16: bool,
}

#[derive(Debug, Args)]
pub struct AlignArgs {
    /// Pairs as TOP BOTTOM [TOP BOTTOM ...] (PNG or JPEG, 2:1, one size per pair).
    #[arg(required_unless_present_any = ["top_dir", "import"], num_args = 2..)]
    pub pairs: Vec<PathBuf>,
    /// Instead of matching images: a calibration file, Kalibr's camchain (.yaml) or a stereo
    /// calibration (.json: OpenCV's R and T, top camera first, or euler_deg).
    #[arg(long, conflicts_with_all = ["pairs", "top_dir"])]
    pub import: Option<PathBuf>,
    /// With a camchain: the top and the bottom camera's names, as TOP,BOTTOM.
    #[arg(long, value_delimiter = ',', default_values = ["cam0", "cam1"], value_name = "TOP,BOTTOM", requires = "import")]
    pub cameras: Vec<String>,
    /// The calibration file's camera frames: optical (x right, y down, z toward the image centre
    /// column; Kalibr, OpenCV) or sd360 (x toward the centre column, y left, z up).
    #[arg(long, value_enum, default_value_t = FramesArg::Optical, requires = "import")]
    pub frames: FramesArg,
    /// Every pair of two directories (matched by file name).
    #[arg(long, requires = "bottom_dir", conflicts_with = "pairs")]
    pub top_dir: Option<PathBuf>,
    #[arg(long)]
    pub bottom_dir: Option<PathBuf>,
    /// The rig file to write (JSON).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Distance between the camera centres, metres, recorded in the rig file (images alone cannot
    /// tell it; `sd360 infer --rig` then uses it).
    #[arg(long, value_parser = baseline)]
    pub baseline: Option<f64>,
    /// Level the top camera by the XMP pose tags of the top images (GPano:PosePitchDegrees and
    /// PoseRollDegrees, written by Ricoh Theta and others), the bar taken as plumb: the rig frame's
    /// vertical is then gravity's.
    #[arg(long)]
    pub pose_tags: bool,
    /// With --pose-tags: no matching; the bottom camera is levelled by its own tags too and only
    /// the turn between the two comes from the images (as good as the cameras' tilt sensors).
    #[arg(long, requires = "pose_tags")]
    pub no_matching: bool,
    /// Larger images are matched at this height.
    #[arg(long, default_value_t = 1024)]
    pub max_rows: usize,
    /// CPU threads (0 = one per core).
    #[arg(long, default_value_t = 0, value_parser = threads)]
    pub threads: usize,
    /// Largest input image, pixels.
    #[arg(long, default_value_t = sd360_core::io::limits::DEFAULT_MAX_PIXELS, value_parser = clap::value_parser!(u64).range(1..))]
    pub max_pixels: u64,
}

#[derive(Debug, Args)]
pub struct DepthArgs {
    /// Disparity map in degrees (.npy, .exr, or 16-bit .png holding degrees × 256).
    pub disparity: PathBuf,
    /// Depth output (.exr, .png, .npy).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Distance between the two cameras, metres.
    #[arg(long, default_value_t = sd360_core::DEFAULT_BASELINE, value_parser = baseline)]
    pub baseline: f64,
    /// Also write a colour-mapped preview PNG (near = warm).
    #[arg(long)]
    pub preview: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct PointcloudArgs {
    /// Depth map in metres (.npy, .exr, or 16-bit .png in millimetres).
    pub depth: PathBuf,
    /// Top colour image for the point colours (same size as the depth map).
    #[arg(long)]
    pub color: Option<PathBuf>,
    /// Output point cloud (.ply).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Write ASCII PLY instead of binary little-endian.
    #[arg(long)]
    pub ascii: bool,
    /// Drop points nearer than this, metres.
    #[arg(long, default_value_t = 0.0)]
    pub min_range: f32,
    /// Drop points farther than this, metres.
    #[arg(long, value_parser = positive_metres)]
    pub max_range: Option<f32>,
    /// Fraction of rows dropped at each pole, where depth is ill-conditioned (e.g. 0.05).
    #[arg(long, default_value_t = 0.0, value_parser = pole_fraction)]
    pub pole_crop: f32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BackendArg {
    /// wgpu on a hardware GPU; tract on the CPU when only a software adapter or none exists.
    Auto,
    /// wgpu, software adapters (lavapipe, llvmpipe) included.
    Gpu,
    /// tract on the CPU.
    Cpu,
    /// tract on the CPU, every convolution on the direct kernel (no Winograd): to compare.
    CpuDirect,
}

impl BackendArg {
    pub fn choice(self) -> sd360_core::backend::Choice {
        use sd360_core::backend::Choice;
        match self {
            BackendArg::Auto => Choice::Auto,
            BackendArg::Gpu => Choice::Gpu,
            BackendArg::Cpu => Choice::Cpu,
            BackendArg::CpuDirect => Choice::CpuDirect,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PrecisionArg {
    Auto,
    Fp32,
    Bf16,
}

impl PrecisionArg {
    /// The precision the CPU backend runs for `backend` and a model (`built_in`: the shipped
    /// default, the one model whose bf16 accuracy we measured).
    pub fn resolve(self, backend: BackendArg, built_in: bool) -> anyhow::Result<sd360_core::backend::tract::Precision> {
        use sd360_core::backend::tract::{bf16_available, Precision};
        match (self, backend) {
            (PrecisionArg::Fp32, _) => Ok(Precision::Fp32),
            (PrecisionArg::Auto, BackendArg::Auto | BackendArg::Cpu) if built_in && bf16_available() => Ok(Precision::Bf16),
            (PrecisionArg::Auto, _) => Ok(Precision::Fp32),
            (PrecisionArg::Bf16, BackendArg::Auto | BackendArg::Cpu) => Ok(Precision::Bf16),
            (PrecisionArg::Bf16, other) => {
                let name = other.to_possible_value().map_or_else(|| "?".to_string(), |v| v.get_name().to_string());
                anyhow::bail!("--precision bf16 is for the CPU's Winograd products (--backend cpu or auto), not --backend {name}")
            }
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BenchBackend {
    /// tract on the CPU (convolutions and the regression on sd360's kernels: AVX-512 or AVX2,
    /// the best the CPU has).
    Cpu,
    /// `cpu` with sd360's AVX2 kernels even where the CPU has AVX-512 (what CPUs without it get).
    CpuAvx2,
    /// `cpu` with every convolution on sd360's direct kernel, none as Winograd (what Winograd
    /// gains).
    CpuDirect,
    /// `cpu` with Winograd F(2, 3) on every axis, no F(4, 3) (what the larger tiles gain).
    CpuF2,
    /// `cpu` with bf16 products where they are faster (`--precision bf16`; CPUs with
    /// AVX512-BF16): the 2-D layers on F(2, 3) in bf16, the 3-D ones on F(4, 3) in fp32.
    CpuBf16,
    /// tract on the CPU with sd360's graph rewrites but tract's own convolutions (what the
    /// kernel gains).
    CpuTractConv,
    /// tract on the plain export, without sd360's graph rewrites (what they gain).
    CpuPlain,
    /// Our WGSL kernels through wgpu (software adapters too, when named).
    Gpu,
    /// Semi-global matching (`--method sgm`, no network) on a pair of the model's size.
    Sgm,
    /// `sgm` at one height (`--sgm-coarse-from 0`): what the half-height check costs.
    SgmOne,
    /// `cpu` (fp32) and `sgm` together as `--method fused` runs them: its `network` row is the
    /// network alone, its `estimate` row both and the merge.
    Fused,
}

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Model heights; each model takes H x 2H images (graph input H x (2H + 64), wrap padding).
    #[arg(long, value_delimiter = ',', default_value = "256,512")]
    pub sizes: Vec<usize>,
    /// Timed runs per engine and size (after the warm-up).
    #[arg(long, default_value_t = 3)]
    pub runs: usize,
    /// Untimed runs first.
    #[arg(long, default_value_t = 1)]
    pub warmup: usize,
    /// Our backends to time (default: cpu, gpu when a hardware adapter exists, and sgm).
    #[arg(long, value_delimiter = ',')]
    pub backends: Option<Vec<BenchBackend>>,
    /// CPU threads for every engine (0 = each engine's default; ours: one per core).
    #[arg(long, default_value_t = 0, value_parser = threads)]
    pub threads: usize,
    /// Python interpreter with python-export's requirements (default: the repository's
    /// .venv/bin/python if it exists, else python3).
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// Do not run Python (no PyTorch/onnxruntime timings; models from the cache or --model).
    #[arg(long)]
    pub no_python: bool,
    /// After timing, run tract once more timing every node, and show where the CPU time goes.
    #[arg(long)]
    pub profile: bool,
    /// Write every figure here (.json).
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Time only this model file (our backends; no Python, so no ratios), instead of --sizes.
    #[arg(long, conflicts_with = "sizes")]
    pub model: Option<PathBuf>,
    /// Seed of the random weights and inputs.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Folder of the exported models (default: target/bench in the repository).
    #[arg(long)]
    pub cache: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct BenchWorkerArgs {
    #[arg(long)]
    pub model: PathBuf,
    #[arg(long)]
    pub backend: BenchBackend,
    #[arg(long, default_value_t = 3)]
    pub runs: usize,
    #[arg(long, default_value_t = 1)]
    pub warmup: usize,
    #[arg(long, default_value_t = 0, value_parser = threads)]
    pub threads: usize,
    #[arg(long)]
    pub profile: bool,
}

/// `--threads`: 0 (one per core) up to four per core; more only thrash (1000 took 85 s for 0.3 s of work).
fn threads(s: &str) -> Result<usize, String> {
    let n: usize = s.parse().map_err(|_| format!("{s:?} is not a whole number"))?;
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
    if n > 4 * cores {
        return Err(format!("{n} threads on {cores} cores; at most {} (0 = one per core)", 4 * cores));
    }
    Ok(n)
}

/// A learning rate in (0, 1].
fn learning_rate(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v > 0.0 && v <= 1.0 => Ok(v),
        _ => Err(format!("{s:?}: a learning rate in (0, 1]")),
    }
}

/// A camera baseline: positive and finite, at most 100 m.
fn baseline(s: &str) -> Result<f64, String> {
    let b: f64 = s.parse().map_err(|_| format!("{s:?} is not a number"))?;
    if !(b.is_finite() && b > 0.0 && b <= 100.0) {
        return Err(format!("{s} m: a baseline must be above 0 and at most 100 metres"));
    }
    Ok(b)
}

fn positive_metres(s: &str) -> Result<f32, String> {
    let v: f32 = s.parse().map_err(|_| format!("{s:?} is not a number"))?;
    if !(v.is_finite() && v > 0.0) {
        return Err(format!("{s}: must be a positive number of metres"));
    }
    Ok(v)
}

/// A fraction of the rows at each pole: in [0, 0.5).
fn pole_fraction(s: &str) -> Result<f32, String> {
    let v: f32 = s.parse().map_err(|_| format!("{s:?} is not a number"))?;
    if !(0.0..0.5).contains(&v) {
        return Err(format!("{s}: a fraction of the rows at each pole must be at least 0 and below 0.5"));
    }
    Ok(v)
}
