//! The Rust side of the PyTorch peer's trainer check (issue 15 item 5,
//! `peer/torch/README.md`): a fixed stage-3 batch from a bag, the trainer's loss terms
//! on it and a few of the trainer's steps (`v2xpnp_pipeline::train::dump_fuse_batch`).
//!
//! ```text
//! cargo run --release -p v2xpnp-pipeline --example train_dump -- \
//!     --bag bags/sample_vc.mcap --init models/weights/lite.safetensors \
//!     --out /tmp/batch.safetensors --weights-out /tmp/init.safetensors \
//!     [--config models/configs/lite.yaml] [--scenes 2] [--iters 3] [--stage-iters N]
//!     [--fuse-lr 1e-3] [--pred-scale 0.1] [--pred-ramp 0.5] [--trained-out W]
//!     [--threads 2] [--seed 0]
//! ```
//!
//! `--init seeded` starts from the seeded initialisation. With `--detections W` it
//! instead prints scene 0's detections by the nodes' inference path with the weights
//! `W` (one JSON line per detection: box, score, trajectory), reading `--out`.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use v2xpnp_models::ModelConfig;
use v2xpnp_pipeline::train::{detections_from_dump, dump_fuse_batch, DumpOptions};

fn main() -> Result<()> {
    let mut config = PathBuf::from("models/configs/lite.yaml");
    let mut opts = DumpOptions {
        model: ModelConfig::lite(),
        bag: "bags/sample_vc.mcap".into(),
        init: Some("models/weights/lite.safetensors".into()),
        seed: 0,
        scenes: 2,
        iters: 3,
        stage_iters: 0,
        fuse_lr: 1e-3,
        pred_scale: 0.1,
        pred_ramp: 0.5,
        out: PathBuf::new(),
        weights_out: PathBuf::new(),
        trained_out: None,
    };
    let mut detections: Option<PathBuf> = None;
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().with_context(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--config" => config = value()?.into(),
            "--bag" => opts.bag = value()?.into(),
            "--init" => {
                let v = value()?;
                opts.init = (v != "seeded").then(|| v.into());
            }
            "--seed" => opts.seed = value()?.parse()?,
            "--scenes" => opts.scenes = value()?.parse()?,
            "--iters" => opts.iters = value()?.parse()?,
            "--stage-iters" => opts.stage_iters = value()?.parse()?,
            "--fuse-lr" => opts.fuse_lr = value()?.parse()?,
            "--pred-scale" => opts.pred_scale = value()?.parse()?,
            "--pred-ramp" => opts.pred_ramp = value()?.parse()?,
            "--out" => opts.out = value()?.into(),
            "--weights-out" => opts.weights_out = value()?.into(),
            "--trained-out" => opts.trained_out = Some(value()?.into()),
            "--threads" => tch::set_num_threads(value()?.parse()?),
            "--detections" => detections = Some(value()?.into()),
            other => bail!("unknown argument {other}"),
        }
    }
    opts.model = ModelConfig::load(&config)?;
    if opts.out.as_os_str().is_empty() {
        bail!("--out is required");
    }
    if let Some(w) = detections {
        for d in detections_from_dump(&opts.model, &w, &opts.out, 0)? {
            println!(
                "{{\"box\": {:?}, \"score\": {}, \"trajectory\": {:?}}}",
                d.box7, d.score, d.trajectory
            );
        }
        return Ok(());
    }
    if opts.weights_out.as_os_str().is_empty() {
        bail!("--weights-out is required");
    }
    let s = dump_fuse_batch(&opts)?;
    eprintln!(
        "train_dump: {} scenes (agents {:?}, positives {:?}); mean loss per step {:?} -> {}",
        opts.scenes,
        s.agents,
        s.positives,
        s.losses,
        opts.out.display()
    );
    Ok(())
}
