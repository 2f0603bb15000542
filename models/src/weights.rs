//! Saving and loading a `VarStore` as safetensors, with errors that name the file
//! and the first tensor that does not fit.
//!
//! [`save`] writes every variable of the store (trainable weights and batch-norm
//! running statistics alike) under its path name (`backbone.blocks.0.0.conv.weight`)
//! in the store's kinds, to `FILE.tmp` and then renames it to `FILE`, so a crash
//! never leaves a half-written checkpoint.
//!
//! [`load`] reads the file, then compares names and shapes with the store before it
//! copies anything: in sorted name order, the first name of the store that the file
//! lacks or has with another shape, else the first name of the file that the store
//! lacks, is reported ([`ModelError::WeightsMissing`], [`ModelError::WeightsShape`],
//! [`ModelError::WeightsUnexpected`]). Values are converted to the store's kind and
//! device.

use std::collections::BTreeMap;
use std::path::Path;

use tch::nn::VarStore;
use tch::{Device, Tensor};

use crate::error::ModelError;

fn file_error(path: &Path, reason: impl std::fmt::Display) -> ModelError {
    ModelError::WeightsFile {
        file: path.display().to_string(),
        reason: reason.to_string(),
    }
}

/// Writes every variable of `vs` to the safetensors file `path`.
///
/// # Errors
///
/// [`ModelError::WeightsFile`] naming the file when it cannot be written.
pub fn save(vs: &VarStore, path: &Path) -> Result<(), ModelError> {
    let vars: BTreeMap<String, Tensor> = vs.variables().into_iter().collect();
    let cpu = tch::no_grad(|| -> Result<Vec<(String, Tensor)>, tch::TchError> {
        vars.iter()
            .map(|(name, t)| {
                Ok((
                    name.clone(),
                    t.f_detach()?.f_to_device(Device::Cpu)?.f_contiguous()?,
                ))
            })
            .collect()
    })?;
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    Tensor::write_safetensors(&cpu, &tmp).map_err(|e| file_error(path, e))?;
    std::fs::rename(&tmp, path)
        .map_err(|e| file_error(path, format!("renaming {}: {e}", tmp.display())))?;
    Ok(())
}

/// Loads the safetensors file `path` into `vs`, which must have exactly the same
/// tensor names and shapes.
///
/// # Errors
///
/// [`ModelError::WeightsFile`] when the file is missing or not safetensors; the
/// first missing, mis-shaped or unexpected tensor otherwise (nothing is copied then).
pub fn load(vs: &mut VarStore, path: &Path) -> Result<(), ModelError> {
    load_checked(vs, path, false).map(|_| ())
}

/// Like [`load`], but the store may have tensors the file lacks (a network that
/// grew a part since the file was written: training's `--init`); those keep their
/// values and their names are returned. Mis-shaped and unexpected tensors are
/// still errors.
///
/// # Errors
///
/// As [`load`], without [`ModelError::WeightsMissing`].
pub fn load_matching(vs: &mut VarStore, path: &Path) -> Result<Vec<String>, ModelError> {
    load_checked(vs, path, true)
}

fn load_checked(
    vs: &mut VarStore,
    path: &Path,
    allow_missing: bool,
) -> Result<Vec<String>, ModelError> {
    if !path.is_file() {
        return Err(file_error(path, "no such file"));
    }
    let file: BTreeMap<String, Tensor> = Tensor::read_safetensors(path)
        .map_err(|e| file_error(path, e))?
        .into_iter()
        .collect();
    let vars: BTreeMap<String, Tensor> = vs.variables().into_iter().collect();
    let name_of = || path.display().to_string();
    let mut missing = Vec::new();
    for (name, var) in &vars {
        match file.get(name) {
            None if allow_missing => missing.push(name.clone()),
            None => {
                return Err(ModelError::WeightsMissing {
                    file: name_of(),
                    name: name.clone(),
                    expected: var.size(),
                })
            }
            Some(t) if t.size() != var.size() => {
                return Err(ModelError::WeightsShape {
                    file: name_of(),
                    name: name.clone(),
                    expected: var.size(),
                    found: t.size(),
                })
            }
            Some(_) => {}
        }
    }
    if let Some((name, t)) = file.iter().find(|(name, _)| !vars.contains_key(*name)) {
        return Err(ModelError::WeightsUnexpected {
            file: name_of(),
            name: name.clone(),
            found: t.size(),
        });
    }
    tch::no_grad(|| -> Result<(), ModelError> {
        for (name, var) in &vars {
            if let Some(src) = file.get(name) {
                let mut dst = var.shallow_clone();
                dst.f_copy_(&src.f_to_kind(var.kind())?)?;
            }
        }
        Ok(())
    })?;
    Ok(missing)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)] // reason: a failed unwrap is a failed test
mod tests {
    use super::*;
    use crate::backbone::ConvBnRelu;
    use tch::nn::{self, Module, ModuleT};
    use tch::Kind;

    /// A small module with trainable weights and batch-norm statistics.
    #[derive(Debug)]
    struct Small {
        block: ConvBnRelu,
        out: nn::Linear,
    }

    impl Small {
        fn new(p: nn::Path) -> Self {
            Self {
                block: ConvBnRelu::new(&p / "block", 3, 4, 3, 1, 1),
                out: nn::linear(&p / "out", 4 * 5 * 5, 2, Default::default()),
            }
        }

        fn forward(&self, x: &Tensor, train: bool) -> Tensor {
            self.out
                .forward(&self.block.forward_t(x, train).flatten(1, -1))
        }
    }

    fn store(seed: i64) -> (VarStore, Small) {
        tch::manual_seed(seed);
        let vs = VarStore::new(Device::Cpu);
        let m = Small::new(vs.root() / "small");
        (vs, m)
    }

    #[test]
    fn save_then_load_gives_identical_outputs() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.safetensors");
        let (vs, m) = store(1);
        let x = Tensor::randn([2, 3, 5, 5], (Kind::Float, Device::Cpu));
        // Move the running statistics away from their initial values.
        let _ = m.forward(&(&x * 3.0 + 1.0), true);
        let want = m.forward(&x, false);
        save(&vs, &path).unwrap();
        assert!(!dir.path().join("w.safetensors.tmp").exists());
        let (mut vs2, m2) = store(2);
        assert!(!m2.forward(&x, false).allclose(&want, 1e-6, 1e-6, false));
        load(&mut vs2, &path).unwrap();
        assert!(m2.forward(&x, false).equal(&want));
        // Still trainable after loading.
        assert!(vs2.trainable_variables().iter().all(|v| v.requires_grad()));
    }

    #[test]
    fn a_missing_file_is_named() {
        let (mut vs, _m) = store(0);
        let err = load(&mut vs, Path::new("/nonexistent/dir/w.safetensors"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("/nonexistent/dir/w.safetensors") && err.contains("no such file"),
            "{err}"
        );
        let dir = tempfile::tempdir().unwrap();
        let junk = dir.path().join("junk.safetensors");
        std::fs::write(&junk, b"not a safetensors file").unwrap();
        let err = load(&mut vs, &junk).unwrap_err().to_string();
        assert!(err.contains("junk.safetensors"), "{err}");
    }

    #[test]
    fn extra_missing_and_reshaped_tensors_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("w.safetensors");
        let (mut vs, _m) = store(0);

        // The file has one more tensor.
        let (extra, _) = store(0);
        let _ = extra.root().zeros("zz_extra", &[3]);
        save(&extra, &file).unwrap();
        let err = load(&mut vs, &file).unwrap_err();
        assert!(
            matches!(&err, ModelError::WeightsUnexpected { name, found, .. } if name == "zz_extra" && found == &[3]),
            "{err}"
        );
        assert!(err.to_string().contains("w.safetensors"), "{err}");

        // The file lacks one: a store without the linear layer.
        let fewer = VarStore::new(Device::Cpu);
        let _ = ConvBnRelu::new(fewer.root() / "small" / "block", 3, 4, 3, 1, 1);
        save(&fewer, &file).unwrap();
        let err = load(&mut vs, &file).unwrap_err();
        assert!(
            matches!(&err, ModelError::WeightsMissing { name, expected, .. } if name == "small.out.bias" && expected == &[2]),
            "{err}"
        );
        // load_matching takes what is there and names what is not.
        let var = |s: &VarStore, name: &str| s.variables()[name].shallow_clone();
        let before = var(&vs, "small.out.weight").copy();
        let missing = load_matching(&mut vs, &file).unwrap();
        assert_eq!(missing, vec!["small.out.bias", "small.out.weight"]);
        assert!(var(&vs, "small.out.weight").equal(&before));
        let conv = var(&fewer, "small.block.conv.weight");
        assert!(var(&vs, "small.block.conv.weight").equal(&conv));

        // One tensor has another shape: 5 output channels instead of 4.
        let other = VarStore::new(Device::Cpu);
        let _ = ConvBnRelu::new(other.root() / "small" / "block", 3, 5, 3, 1, 1);
        let _ = nn::linear(
            other.root() / "small" / "out",
            4 * 5 * 5,
            2,
            Default::default(),
        );
        save(&other, &file).unwrap();
        assert!(load_matching(&mut vs, &file).is_err());
        let err = load(&mut vs, &file).unwrap_err();
        assert!(
            matches!(&err, ModelError::WeightsShape { name, expected, found, .. }
                if name == "small.block.bn.bias" && expected == &[4] && found == &[5]),
            "{err}"
        );
        let msg = err.to_string();
        assert!(
            msg.contains("small.block.bn.bias") && msg.contains("[4]") && msg.contains("[5]"),
            "{msg}"
        );
    }
}
