//! Scene files (TOML): the volume, the grid, the deformation transfer function (materials),
//! the interactions and the pipeline settings. Every key is checked; a bad one is refused with
//! an error that names it.

use std::path::{Path, PathBuf};

use glam::{DVec3, UVec3, Vec3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::grid::coefficients::validate_materials;
use crate::grid::{GridGeometry, Material, ModelBox};
use crate::render::Camera;
use crate::vk::DeviceInfo;
use crate::volume::transfer::OpticalTf;
use crate::volume::{phantom, raw, Volume};

mod spec;
pub use spec::*;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    pub volume: VolumeSpec,
    pub grid: GridSpec,
    #[serde(default, rename = "material")]
    pub materials: Vec<Material>,
    #[serde(default, rename = "interaction")]
    pub interactions: Vec<Interaction>,
    #[serde(default)]
    pub pipeline: PipelineSpec,
    #[serde(default)]
    pub transfer_function: TransferFunctionSpec,
    #[serde(default)]
    pub camera: Camera,
    #[serde(default)]
    pub render: RenderSpec,
    /// The scene file's directory; relative volume paths resolve against it.
    #[serde(skip)]
    pub base_dir: PathBuf,
}

impl Scene {
    pub fn parse(text: &str, origin: &str) -> Result<Self> {
        let scene: Scene =
            toml::from_str(text).map_err(|e| Error::input(origin, e.to_string().trim_end().to_string()))?;
        Ok(scene)
    }

    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let mut s = Self::parse(&text, &path.display().to_string())?;
        s.base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Ok(s)
    }

    /// Checks everything that needs no device and no volume data.
    pub fn validate(&self) -> Result<()> {
        let g = UVec3::from_array(self.grid.dims);
        if g.min_element() == 0 {
            return Err(Error::input("grid.dims", format!("every dimension must be at least 1, got {g}")));
        }
        if self.preset_is_fitted() {
            // The preset's materials come with the volume; the scene's own must be sound now.
            if !self.materials.is_empty() {
                validate_materials(&self.materials)?;
            }
            if let Some(points) = &self.transfer_function.points {
                OpticalTf::from_rows(points, "transfer_function.points")?;
            }
        } else {
            let (_, materials) = self.transfer_functions()?;
            validate_materials(&materials)?;
        }
        self.camera.validate("camera")?;
        let r = &self.render;
        if r.width == 0 || r.height == 0 || r.width > 8192 || r.height > 8192 {
            return Err(Error::input(
                "render.width",
                format!("the viewport must be 1..=8192 pixels a side, got {}x{}", r.width, r.height),
            ));
        }
        if !(r.slab.is_finite() && r.slab >= 1e-4 && r.slab <= 0.25) {
            return Err(Error::input("render.slab", format!("must lie in [1e-4, 0.25] model units, got {}", r.slab)));
        }
        let p = &self.pipeline;
        if p.max_passes == 0 || p.max_passes > 1_000_000 {
            return Err(Error::input(
                "pipeline.max_passes",
                format!("must be between 1 and 1000000, got {}", p.max_passes),
            ));
        }
        if p.batch == 0 || p.batch > 1024 {
            return Err(Error::input("pipeline.batch", format!("must be between 1 and 1024, got {}", p.batch)));
        }
        if p.chainmail_local_cap < 2 || p.chainmail_local_cap > 4096 {
            return Err(Error::input(
                "pipeline.chainmail_local_cap",
                format!("must be between 2 and 4096, got {}", p.chainmail_local_cap),
            ));
        }
        if !p.epsilon.is_finite() || p.epsilon < 0.0 || p.epsilon > 0.1 {
            return Err(Error::input(
                "pipeline.epsilon",
                format!("must lie in [0, 0.1] (units of h), got {}", p.epsilon),
            ));
        }
        if !p.relax_epsilon.is_finite() || p.relax_epsilon < 0.0 || p.relax_epsilon > 1.0 {
            return Err(Error::input(
                "pipeline.relax_epsilon",
                format!("must lie in [0, 1] (units of h), got {}", p.relax_epsilon),
            ));
        }
        if p.relax_steps > 100_000 {
            return Err(Error::input("pipeline.relax_steps", format!("must be at most 100000, got {}", p.relax_steps)));
        }
        if p.relax_idle_max_passes > 1_000_000 {
            return Err(Error::input(
                "pipeline.relax_idle_max_passes",
                format!("must be at most 1000000, got {}", p.relax_idle_max_passes),
            ));
        }
        if !p.relax_band.is_finite() || !(0.0..=1.0).contains(&p.relax_band) {
            return Err(Error::input(
                "pipeline.relax_band",
                format!("must lie in [0, 1] (units of h), got {}", p.relax_band),
            ));
        }
        if p.invert_iterations > 100_000 {
            return Err(Error::input(
                "pipeline.invert_iterations",
                format!("must be at most 100000, got {}", p.invert_iterations),
            ));
        }
        if !p.invert_tol.is_finite() || p.invert_tol < 0.0 {
            return Err(Error::input(
                "pipeline.invert_tol",
                format!("must be a finite number >= 0, got {}", p.invert_tol),
            ));
        }
        if !p.invert_damping.is_finite() || !(p.invert_damping > 0.0 && p.invert_damping <= 2.0) {
            return Err(Error::input(
                "pipeline.invert_damping",
                format!("must lie in (0, 2] (1 = undamped), got {}", p.invert_damping),
            ));
        }
        let budget = self.grid.budget_mib();
        if !budget.is_finite() || budget <= 0.0 {
            return Err(Error::input("grid.memory_budget", format!("must be a positive number of MiB, got {budget}")));
        }
        let r = self.grid.release_epsilon;
        if !r.is_finite() || !(0.0..=0.1).contains(&r) {
            return Err(Error::input("grid.release_epsilon", format!("must lie in [0, 0.1] (units of h), got {r}")));
        }
        if let Some(c) = self.grid.pool_chunk {
            if !(1..=65535).contains(&c) {
                return Err(Error::input("grid.pool_chunk", format!("must lie in 1..=65535 bricks, got {c}")));
            }
        }
        if let Some(b) = self.grid.brick {
            if b != 8 && b != 16 {
                return Err(Error::input("grid.brick", format!("must be 8 or 16, got {b}")));
            }
        }
        if self.grid.bricked() {
            for b in [self.grid.brick.unwrap_or(8), self.grid.brick.unwrap_or(16)] {
                let (f, i) = self.grid.capacities(b);
                if f < 1 || i < 1 {
                    // Forward: 52 bytes per element (A, B, start, material) from three quarters;
                    // inverse: its texel from a quarter.
                    let n = (b as f64).powi(3);
                    let inverse = self.grid.precision().inverse_texel_bytes() as f64;
                    let need = (52.0 * n / 0.75).max(inverse * n / 0.25) / 1048576.0;
                    return Err(Error::input(
                        "grid.memory_budget",
                        format!(
                            "{} MiB is below one brick per pool ({need:.3} MiB for {b}³ bricks); raise it or use storage = \"dense\"",
                            self.grid.budget_mib()
                        ),
                    ));
                }
            }
        }
        if let Some(d) = self.grid.inverse_dims {
            if d.contains(&0) {
                return Err(Error::input(
                    "grid.inverse_dims",
                    format!("every dimension must be at least 1, got {d:?}"),
                ));
            }
        }
        let v = &self.volume;
        if let Some(s) = v.spacing {
            let s = DVec3::from_array(s);
            if !s.is_finite() || s.min_element() <= 0.0 {
                return Err(Error::input("volume.spacing", format!("must be finite and positive, got {s}")));
            }
        }
        if let Some(name) = v.source.strip_prefix("phantom:") {
            if !phantom::NAMES.contains(&name) {
                phantom::generate(name, UVec3::ONE, DVec3::ONE)?;
            }
            if v.size.is_none() {
                return Err(Error::input("volume.size", "a phantom needs size = [x, y, z]"));
            }
            for (k, set) in [("volume.dims", v.dims.is_some()), ("volume.type", v.voxel_type.is_some())] {
                if set {
                    return Err(Error::input(k, "only raw files take this key; phantoms use size"));
                }
            }
        } else if crate::volume::is_known_format(Path::new(&v.source)) {
            for (k, set) in [
                ("volume.dims", v.dims.is_some()),
                ("volume.type", v.voxel_type.is_some()),
                ("volume.size", v.size.is_some()),
                ("volume.spacing", v.spacing.is_some()),
            ] {
                if set {
                    return Err(Error::input(k, format!("`{}` carries its own header; remove this key", v.source)));
                }
            }
        } else {
            for (k, missing) in [
                ("volume.dims", v.dims.is_none()),
                ("volume.type", v.voxel_type.is_none()),
                ("volume.spacing", v.spacing.is_none()),
            ] {
                if missing {
                    return Err(Error::input(k, format!("a raw volume (`{}`) needs dims, type and spacing", v.source)));
                }
            }
        }
        if let Some(size) = v.size.or(v.dims) {
            let key = if v.size.is_some() { "volume.size" } else { "volume.dims" };
            crate::volume::check_dims(UVec3::from_array(size), key)?;
            crate::volume::voxel_count(UVec3::from_array(size), key)?;
        }
        let r = &self.render;
        for (i, it) in self.interactions.iter().enumerate() {
            match it {
                Interaction::Grab { at, mv, .. } => {
                    finite3(*at, &format!("interaction[{i}].at"))?;
                    check_move(Vec3::from_array(*mv), &format!("interaction[{i}].move"))?;
                }
                Interaction::Drag { from, to, .. } => {
                    for (k, p) in [("from", from), ("to", to)] {
                        let inside = p.iter().all(|v| v.is_finite())
                            && (0.0..=r.width as f32).contains(&p[0])
                            && (0.0..=r.height as f32).contains(&p[1]);
                        if !inside {
                            return Err(Error::input(
                                &format!("interaction[{i}].{k}"),
                                format!("{p:?} must be a pixel inside the {}x{} viewport", r.width, r.height),
                            ));
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// The physical extent without loading the volume (for the model box).
    pub fn volume_extent_mm(&self) -> Option<DVec3> {
        let dims = self.volume.size.or(self.volume.dims)?;
        let spacing = self.volume.spacing.unwrap_or([1.0; 3]);
        Some(UVec3::from_array(dims).as_dvec3() * DVec3::from_array(spacing))
    }

    /// Whether the preset is fitted to the volume (`auto`, `mri-head`) and not yet resolved.
    pub fn preset_is_fitted(&self) -> bool {
        self.transfer_function.preset.as_deref().is_some_and(|p| crate::volume::preset::FITTED.contains(&p))
    }

    /// Resolves a fitted preset against the loaded volume: the scene then carries the chosen
    /// preset (or the fitted transfer function's points and materials), unless it gives its own
    /// points or materials, which win as they do over any preset. Returns what was chosen.
    pub fn resolve_preset(
        &mut self,
        volume: &crate::volume::Volume,
    ) -> Result<Option<crate::volume::preset::PresetChoice>> {
        if !self.preset_is_fitted() {
            return Ok(None);
        }
        let requested = self.transfer_function.preset.clone().unwrap_or_default();
        let mut choice = crate::volume::preset::choose(&requested, volume)?;
        let kept: Vec<&str> =
            [(self.transfer_function.points.is_some(), "optical TF points"), (!self.materials.is_empty(), "materials")]
                .iter()
                .filter_map(|&(k, what)| k.then_some(what))
                .collect();
        if !kept.is_empty() {
            choice.reason += &format!("; the scene's own {} kept", kept.join(" and "));
        }
        if choice.name == "mri-head" {
            if self.transfer_function.points.is_none() {
                let rows = choice.tf.points.iter().map(|p| [p.value, p.rgb[0], p.rgb[1], p.rgb[2], p.alpha]).collect();
                self.transfer_function.points = Some(rows);
            }
            if self.materials.is_empty() {
                self.materials = choice.materials.clone();
            }
            self.transfer_function.preset = None;
        } else {
            self.transfer_function.preset = Some(choice.name.to_string());
        }
        Ok(Some(choice))
    }

    /// The optical TF and the materials: a preset gives both; explicit `points` replace the
    /// preset's optical TF and `[[material]]` entries its materials. Without a preset, the
    /// optical TF is the `ct-head` one and the materials are the scene's.
    pub fn transfer_functions(&self) -> Result<(OpticalTf, Vec<crate::grid::Material>)> {
        let tfs = &self.transfer_function;
        let (mut tf, mut materials) = OpticalTf::preset(tfs.preset.as_deref().unwrap_or("ct-head"))?;
        if let Some(points) = &tfs.points {
            tf = OpticalTf::from_rows(points, "transfer_function.points")?;
        }
        if !self.materials.is_empty() || tfs.preset.is_none() {
            materials = self.materials.clone();
        }
        Ok((tf, materials))
    }

    /// Checks grabs against the model box.
    pub fn validate_interactions(&self, model_box: &ModelBox) -> Result<()> {
        for (i, it) in self.interactions.iter().enumerate() {
            let Interaction::Grab { at, .. } = it else { continue };
            let at = finite3(*at, &format!("interaction[{i}].at"))?;
            if !model_box.contains(at) {
                return Err(Error::input(
                    &format!("interaction[{i}].at"),
                    format!("grab point {at} lies outside the model box [0, {}]", model_box.extent),
                ));
            }
        }
        Ok(())
    }

    /// Checks the grid and volume against the device's limits.
    pub fn validate_for_device(&self, info: &DeviceInfo) -> Result<()> {
        let max = info.max_image_dimension_3d;
        let g = UVec3::from_array(self.grid.dims);
        if g.max_element() > max {
            return Err(Error::input(
                "grid.dims",
                format!("{g} exceeds the device's maxImageDimension3D of {max} on `{}`", info.name),
            ));
        }
        if let Some(d) = self.grid.inverse_dims {
            let d = UVec3::from_array(d);
            if d.max_element() > max {
                return Err(Error::input(
                    "grid.inverse_dims",
                    format!("{d} exceeds the device's maxImageDimension3D of {max} on `{}`", info.name),
                ));
            }
        }
        let bytes = g.as_u64vec3().element_product() * 16;
        if !self.grid.bricked() && info.max_memory_allocation_size > 0 && bytes > info.max_memory_allocation_size {
            return Err(Error::input(
                "grid.dims",
                format!(
                    "{g} needs {} MiB per RGBA32F grid image, over the device's maxMemoryAllocationSize of {} MiB; use a coarser grid or storage = \"bricked\"",
                    bytes >> 20,
                    info.max_memory_allocation_size >> 20
                ),
            ));
        }
        if let Some(v) = self.volume.size.or(self.volume.dims) {
            let v = UVec3::from_array(v);
            if v.max_element() > max {
                return Err(Error::input(
                    "volume",
                    format!("dims {v} exceed the device's maxImageDimension3D of {max} on `{}`", info.name),
                ));
            }
        }
        Ok(())
    }

    pub fn load_volume(&self) -> Result<Volume> {
        let v = &self.volume;
        let spacing = DVec3::from_array(v.spacing.unwrap_or([1.0; 3]));
        if let Some(name) = v.source.strip_prefix("phantom:") {
            let size = v.size.ok_or_else(|| Error::input("volume.size", "a phantom needs size = [x, y, z]"))?;
            return phantom::generate(name, UVec3::from_array(size), spacing);
        }
        let path = self.base_dir.join(&v.source);
        if crate::volume::is_known_format(&path) {
            return crate::volume::load_file(&path);
        }
        let dims = v.dims.ok_or_else(|| Error::input("volume.dims", "a raw volume needs dims"))?;
        let ty = v.voxel_type.ok_or_else(|| Error::input("volume.type", "a raw volume needs type"))?;
        raw::load(&path, UVec3::from_array(dims), ty, spacing, v.endian.unwrap_or_default())
    }

    pub fn geometry(&self, model_box: ModelBox) -> Result<GridGeometry> {
        GridGeometry::new(UVec3::from_array(self.grid.dims), model_box)
    }

    pub fn inverse_geometry(&self, model_box: ModelBox) -> Result<GridGeometry> {
        GridGeometry::new(UVec3::from_array(self.grid.inverse_dims.unwrap_or(self.grid.dims)), model_box).map_err(|e| {
            match e {
                Error::Input { message, .. } => Error::Input { key: "grid.inverse_dims".into(), message },
                e => e,
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
[volume]
source = "phantom:sphere"
size = [16, 16, 16]

[grid]
dims = [8, 8, 8]

[[material]]
range = [-2000, 3000]
amin = 0.8
amax = 1.2
shear = 0.1

[[interaction]]
kind = "grab"
at = [0.5, 0.5, 0.5]
move = [0.05, 0, 0]
"#;

    fn err(text: &str) -> String {
        match Scene::parse(text, "t.toml").and_then(|s| s.validate().map(|_| s)) {
            Ok(_) => panic!("accepted:\n{text}"),
            Err(e) => {
                assert!(e.is_user_input());
                e.to_string()
            }
        }
    }

    #[test]
    fn good_scene_parses() {
        let s = Scene::parse(GOOD, "t").unwrap();
        s.validate().unwrap();
        assert_eq!(s.pipeline.max_passes, 10_000);
        assert_eq!(s.interactions[0], Interaction::grab([0.5, 0.5, 0.5], [0.05, 0.0, 0.0], false));
    }

    #[test]
    fn bad_scenes_name_the_key() {
        assert!(err(&GOOD.replace("dims = [8, 8, 8]", "dims = [8, 8, 8]\ncolour = 1")).contains("colour"));
        assert!(err(&GOOD.replace("amin = 0.8", "amin = 1.5")).contains("material[0].amin"));
        assert!(err(&GOOD.replace("amax = 1.2", "amax = 0.5")).contains("material[0].amax"));
        assert!(err(&GOOD.replace("shear = 0.1", "shear = -0.1")).contains("material[0].shear"));
        assert!(err(&GOOD.replace("shear = 0.1", "shear = nan")).contains("material[0]"));
        assert!(err(&GOOD.replace("dims = [8, 8, 8]", "dims = [8, 0, 8]")).contains("grid.dims"));
        assert!(err(&GOOD.replace("move = [0.05, 0, 0]", "move = [nan, 0, 0]")).contains("interaction[0].move"));
        assert!(err(&GOOD.replace("kind = \"grab\"", "kind = \"poke\"")).contains("poke"));
    }

    #[test]
    fn grab_outside_the_box_is_refused() {
        let s = Scene::parse(&GOOD.replace("at = [0.5, 0.5, 0.5]", "at = [0.5, 1.5, 0.5]"), "t").unwrap();
        let e = s.validate_interactions(&ModelBox::unit()).unwrap_err().to_string();
        assert!(e.contains("interaction[0].at") && e.contains("outside"), "{e}");
    }
}
