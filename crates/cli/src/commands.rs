//! The subcommands.

use crate::args::{Cli, Command, RawArgs};
use crate::failure::{Failure, WithPath};
use serde_json::json;
use std::path::Path;
use std::time::Duration;
use volstream_format::{self as format, FileInfo, OutputFormat, RawSpec};
use volstream_volume::{Axis, Box3, Volume, VoxelSource, VoxelType};

/// Runs one command.
pub fn run(cli: Cli) -> Result<(), Failure> {
    match cli.command {
        Command::Info { file, json, raw } => {
            if crate::codec_cmds::is_store(&file) {
                crate::codec_cmds::info(&file, json)
            } else {
                info(&file, json, &raw)
            }
        }
        Command::Encode {
            input,
            output,
            levels,
            brick,
            codec,
            fixed_model,
            zstd,
            raw,
        } => crate::codec_cmds::encode(
            &input,
            &output,
            crate::codec_cmds::EncodeChoices {
                levels,
                brick,
                codec: codec.into(),
                fit_model: !fixed_model,
                zstd_level: zstd.zstd_level,
            },
            &raw,
        ),
        Command::Decode {
            store,
            output,
            level,
            roi,
            window,
        } => crate::codec_cmds::decode(&store, &output, level, roi, window),
        Command::Oblique {
            store,
            origin,
            u,
            v,
            size,
            level,
            interp,
            window,
            output,
        } => crate::codec_cmds::oblique(
            &store,
            &volstream_store::Plane {
                origin,
                u,
                v,
                width: size.0,
                height: size.1,
            },
            level,
            &interp,
            window,
            &output,
        ),
        Command::Verify { store } => crate::codec_cmds::verify(&store),
        Command::Serve {
            repo,
            addr,
            cache,
            max_rate,
            web,
            max_streams,
            max_subvolume_bytes,
            decoded_cache_bytes,
            codec,
            zstd,
            tokens,
        } => crate::net::serve(crate::net::ServeArgs {
            repo,
            addr,
            cache,
            max_rate,
            web,
            max_streams,
            max_subvolume_bytes,
            decoded_cache_bytes,
            codec,
            zstd_level: zstd.zstd_level,
            tokens,
        }),
        Command::Fetch {
            url,
            dataset,
            roi,
            level,
            context,
            token,
            output,
        } => crate::net::fetch(
            &volstream_client::Request {
                url: &url,
                dataset: &dataset,
                roi,
                level,
                context,
                token: token.as_deref(),
            },
            &output,
        ),
        Command::Convert {
            input,
            output,
            chunk,
            window,
            raw,
        } => {
            let spec = raw_spec(&raw)?;
            let progress = Spinner::start(format!("converting {}", input.display()));
            let source = open_input(&input, spec.as_ref())?;
            let all = source.dims().full_box();
            let written = write_box(source.as_ref(), &all, &input, &output, window, chunk);
            drop(progress);
            written
        }
        Command::Slice {
            file,
            axis,
            index,
            output,
            window,
            raw,
        } => slice(&file, axis, index, &output, window, &raw),
        Command::Extract {
            file,
            roi,
            output,
            chunk,
            window,
            raw,
        } => {
            let spec = raw_spec(&raw)?;
            let source = open_input(&file, spec.as_ref())?;
            roi.check_within(source.dims())
                .map_err(|e| Failure::usage(format!("{}: {e}", file.display())))?;
            write_box(source.as_ref(), &roi, &file, &output, window, chunk)
        }
    }
}

pub(crate) fn raw_spec(raw: &RawArgs) -> Result<Option<RawSpec>, Failure> {
    raw.spec().map_err(Failure::usage)
}

/// The environment variable of the spill threshold (see [`format::Spill`]).
const SPILL_ABOVE_VAR: &str = "VOLSTREAM_SPILL_ABOVE";

/// The spill policy: volumes that cannot be read in place and have more
/// than `VOLSTREAM_SPILL_ABOVE` bytes of voxels (default 1 GiB) are
/// decoded into a temporary file in the system's temporary folder (`TMPDIR`
/// on Unix) instead of memory.
fn spill_from_env() -> Result<format::Spill, Failure> {
    let mut spill = format::Spill::default();
    if let Some(value) = std::env::var_os(SPILL_ABOVE_VAR) {
        let text = value.to_string_lossy();
        spill.above = parse_size(&text).ok_or_else(|| {
            Failure::usage(format!(
                "{SPILL_ABOVE_VAR}={text}: not a size (bytes, or a number with K, M or G)"
            ))
        })?;
    }
    Ok(spill)
}

/// `N`, `NK`, `NM` or `NG` (binary multiples; `KiB`, `MB` ... read alike).
fn parse_size(text: &str) -> Option<u64> {
    let t = text.trim().to_ascii_uppercase();
    let t = t
        .strip_suffix("IB")
        .or_else(|| t.strip_suffix('B'))
        .unwrap_or(&t);
    let (digits, shift) = match t.chars().last()? {
        'K' => (&t[..t.len() - 1], 10),
        'M' => (&t[..t.len() - 1], 20),
        'G' => (&t[..t.len() - 1], 30),
        _ => (t, 0),
    };
    digits.trim().parse::<u64>().ok()?.checked_mul(1 << shift)
}

/// What a spill takes, said: the volume, the size of its temporary file
/// where known, the folder, and the variables that choose them.
fn spill_message(spill: &format::Spill, input: &Path, bytes: Option<u64>) -> String {
    let size = match bytes {
        Some(b) => format!("{:.1} MB", b as f64 / 1e6),
        None => format!("more than {:.1} MB", spill.above as f64 / 1e6),
    };
    format!(
        "decoding {} into a temporary file of {size} in {} to read it box by box \
         ({SPILL_ABOVE_VAR} sets the size above which, TMPDIR the folder)",
        input.display(),
        spill.dir.display()
    )
}

/// The spill policy of the environment ([`spill_from_env`]), giving `tell`
/// the [`spill_message`] of each spill.
pub(crate) fn spill_from_env_telling(
    tell: impl Fn(&str) + Send + Sync + 'static,
) -> Result<format::Spill, Failure> {
    let spill = spill_from_env()?;
    let told = spill.clone();
    Ok(spill.with_notice(move |input, bytes| tell(&spill_message(&told, input, bytes))))
}

/// Opens an input volume for box-by-box reading, with the spill policy of
/// the environment; a spill is said on stderr.
pub(crate) fn open_input(
    file: &Path,
    spec: Option<&RawSpec>,
) -> Result<Box<dyn VoxelSource + Send>, Failure> {
    let spill = spill_from_env_telling(|m| eprintln!("volstream: note: {m}"))?;
    format::open_source_with(file, spec, &spill).at(file)
}

fn read_box(source: &(dyn VoxelSource + Send), roi: &Box3, path: &Path) -> Result<Volume, Failure> {
    let vol = source
        .read_box(roi)
        .map_err(|e| Failure::usage(format!("{}: {e}", path.display())))?;
    Ok(vol.with_spacing(source.spacing()))
}

/// Writes `roi` of `source` to `output`, in the format its extension
/// names: slab by slab along z where that format streams (raw, NIfTI,
/// NRRD; see [`format::SlabWriter`]), so that memory holds about one slab
/// of output besides what the source keeps, whatever the volume's size;
/// whole where the format needs all of it first (VOL's exact narrowing,
/// colour voxels checked for opacity, `--chunk`).
fn write_box(
    source: &(dyn VoxelSource + Send),
    roi: &Box3,
    input: &Path,
    output: &Path,
    window: Option<(f64, f64)>,
    chunk: Option<usize>,
) -> Result<(), Failure> {
    let dims = roi.dims();
    let out_voxel = output_voxel(source.voxel(), window);
    if chunk.is_none() {
        if let Some(mut writer) = format::SlabWriter::create(output, dims, out_voxel).at(output)? {
            // Whole 64-plane layers where that many fit, as a store's
            // decode has with the default brick.
            let planes =
                crate::codec_cmds::slab_planes(dims.x * dims.y * out_voxel.bytes_per_voxel(), 64);
            let mut z = roi.min[2];
            while z < roi.max[2] {
                let mut slab = *roi;
                slab.min[2] = z;
                slab.max[2] = (z + planes).min(roi.max[2]);
                let part = read_box(source, &slab, input)?;
                let part = prepare_slab(part, z == roi.min[2], input, output, window)?;
                writer.write_slab(&part).at(output)?;
                z = slab.max[2];
            }
            return writer.finish().at(output);
        }
    }
    let vol = read_box(source, roi, input)?;
    let vol = prepare_for_output(vol, input, output, window)?;
    format::write_path(&vol, output, chunk).at(output)
}

/// The voxel type written for `voxel` voxels: `--window` rescales scalars
/// to u8 and colour to RGBA8.
pub(crate) fn output_voxel(voxel: VoxelType, window: Option<(f64, f64)>) -> VoxelType {
    match (window, voxel.components()) {
        (None, _) => voxel,
        (Some(_), 1) => VoxelType::U8,
        (Some(_), _) => VoxelType::Rgba8,
    }
}

/// Applies `--window`, or the exact narrowing to u8 that VOLS needs, and
/// refuses a conversion that would lose information.
pub(crate) fn prepare_for_output(
    vol: Volume,
    input: &Path,
    output: &Path,
    window: Option<(f64, f64)>,
) -> Result<Volume, Failure> {
    let target = OutputFormat::for_path(output).at(output)?;
    let vol = convert_for_output(vol, input, output, target, window)?;
    note_dropped_geometry(&vol, input, output, target);
    Ok(vol)
}

/// VOL and raw files have no field for geometry: says on stderr what of
/// `vol`'s is not kept.
pub(crate) fn note_dropped_geometry(
    vol: &Volume,
    input: &Path,
    output: &Path,
    target: OutputFormat,
) {
    if matches!(target, OutputFormat::Vol(_) | OutputFormat::Raw) {
        let mut dropped = Vec::new();
        if vol.spacing().is_some() {
            dropped.push("spacing");
        }
        if vol.origin().is_some() {
            dropped.push("origin");
        }
        if vol.metadata().orientation.is_some() {
            dropped.push("orientation");
        }
        if !dropped.is_empty() {
            eprintln!(
                "volstream: note: {} holds voxels only; {} of {} not kept (use .nii or .nrrd to keep them)",
                output.display(),
                dropped.join(", "),
                input.display()
            );
        }
    }
}

/// [`prepare_for_output`] for one slab of a volume written in slabs: the
/// window (the only conversion a streaming format needs), and the note on
/// dropped geometry once, with the first slab.
pub(crate) fn prepare_slab(
    slab: Volume,
    first: bool,
    input: &Path,
    output: &Path,
    window: Option<(f64, f64)>,
) -> Result<Volume, Failure> {
    let target = OutputFormat::for_path(output).at(output)?;
    let slab = convert_for_output(slab, input, output, target, window)?;
    if first {
        note_dropped_geometry(&slab, input, output, target);
    }
    Ok(slab)
}

fn convert_for_output(
    vol: Volume,
    input: &Path,
    output: &Path,
    target: OutputFormat,
    window: Option<(f64, f64)>,
) -> Result<Volume, Failure> {
    let vol = match window {
        Some((lo, hi)) => vol
            .window_to_u8(lo, hi)
            .map_err(|e| Failure::usage(format!("{}: {e}", input.display())))?,
        None => vol,
    };
    if target.holds(vol.voxel()) {
        return Ok(vol);
    }
    if let OutputFormat::Vol(flavor) = target {
        let want = flavor.voxel();
        if want == VoxelType::U8 && vol.voxel().components() == 1 && vol.fits_exactly(VoxelType::U8)
        {
            if let Some(v) = vol.convert_exact(VoxelType::U8) {
                return Ok(v);
            }
        }
        let (lo, hi) = vol.value_range();
        let hint = if want == VoxelType::U8 && vol.voxel().components() == 1 {
            "; add --window LO,HI to rescale linearly to 0..255"
        } else {
            ""
        };
        return Err(Failure::usage(format!(
            "{}: {} voxels (values {lo}..{hi}) do not fit {} ({} voxels) without loss{hint}",
            input.display(),
            vol.voxel(),
            output.display(),
            want
        )));
    }
    Ok(vol)
}

fn slice(
    file: &Path,
    axis: Axis,
    index: usize,
    output: &Path,
    window: Option<(f64, f64)>,
    raw: &RawArgs,
) -> Result<(), Failure> {
    let spec = raw_spec(raw)?;
    let source = open_input(file, spec.as_ref())?;
    let dims = source.dims();
    let plane = dims.plane_box(axis, index).ok_or_else(|| {
        Failure::usage(format!(
            "{}: slice index {index} along {axis} is out of range: the extent is {}",
            file.display(),
            dims.get(axis)
        ))
    })?;
    let mut vol = read_box(source.as_ref(), &plane, file)?;
    if let Some((lo, hi)) = window {
        vol = vol
            .window_to_u8(lo, hi)
            .map_err(|e| Failure::usage(format!("{}: {e}", file.display())))?;
    }
    let image = vol
        .slice(axis, 0)
        .map_err(|e| Failure::usage(format!("{}: {e}", file.display())))?;
    format::png_out::write(&image, vol.value_range(), output).at(output)
}

fn info(file: &Path, as_json: bool, raw: &RawArgs) -> Result<(), Failure> {
    let spec = raw_spec(raw)?;
    if spec.is_none() && file.is_dir() && format::dicom::is_dicom_folder(file) {
        let series = format::dicom::list_series(file).at(file)?;
        if series.len() > 1 {
            return print_series(file, &series, as_json);
        }
    }
    let info = format::probe_path(file, spec.as_ref()).at(file)?;
    if as_json {
        outln!(
            "{}",
            serde_json::to_string_pretty(&info_json(&info)).map_err(Failure::runtime)?
        );
    } else {
        print_info(file, &info)?;
    }
    Ok(())
}

fn info_json(i: &FileInfo) -> serde_json::Value {
    json!({
        "format": i.format.name(),
        "variant": i.variant,
        "flavor": i.flavor.map(|f| f.name()),
        "dims": i.dims.to_array(),
        "voxel": i.voxel.name(),
        "spacing": i.spacing,
        "origin": i.origin,
        "chunk": i.chunk,
        "scaling": i.scaling.map(|(slope, inter)| json!({"slope": slope, "inter": inter})),
        "file_bytes": i.file_bytes,
        "voxel_bytes": i.dims.byte_len(i.voxel),
        "orientation": i.metadata.orientation.map(|o| json!({
            "space": o.space.name(),
            "directions": o.directions,
        })),
        "nifti": i.metadata.nifti.map(|x| json!({
            "version": i.nifti_version,
            "qform_code": x.qform_code,
            "sform_code": x.sform_code,
            "qform": x.qform,
            "sform": x.sform,
        })),
        "rgb": i.metadata.opaque_rgb,
        "dicom": i.dicom.as_ref().map(|d| json!({
            "series_count": d.series_count,
            "series_index": d.series_index,
            "series_id": d.series_id,
            "modality": d.modality,
            "files": d.files,
            "images": d.images,
            "transfer_syntaxes": d.transfer_syntaxes,
            "photometric": d.photometric,
            "rescale_applied": d.rescaled,
        })),
    })
}

/// The series of a DICOM folder that holds several (de-identified: index,
/// opaque id, modality, geometry).
fn print_series(
    file: &Path,
    series: &[format::dicom::SeriesInfo],
    as_json: bool,
) -> Result<(), Failure> {
    let pick = |s: &format::dicom::SeriesInfo| format!("{}#{}", file.display(), s.index);
    if as_json {
        let list: Vec<_> = series
            .iter()
            .map(|s| {
                json!({
                    "index": s.index,
                    "id": s.id,
                    "path": pick(s),
                    "modality": s.modality,
                    "files": s.files,
                    "images": s.images,
                    "dims": s.stack.as_ref().map(|t| t.dims.to_array()),
                    "voxel": s.stack.as_ref().map(|t| t.voxel.name()),
                    "spacing": s.stack.as_ref().map(|t| t.spacing),
                    "problem": s.problem,
                })
            })
            .collect();
        let v = json!({"format": "dicom", "series_count": series.len(), "series": list});
        outln!(
            "{}",
            serde_json::to_string_pretty(&v).map_err(Failure::runtime)?
        );
    } else {
        outln!("file     {}", file.display());
        outln!("format   dicom folder, {} series", series.len());
        for s in series {
            let shape = match (&s.stack, &s.problem) {
                (Some(t), _) => format!("{} x {} x {} {}", t.dims.x, t.dims.y, t.dims.z, t.voxel),
                (None, p) => format!("not a volume: {}", p.as_deref().unwrap_or("?")),
            };
            outln!(
                "series   {} id {} {} {} images: {shape}",
                pick(s),
                s.id,
                s.modality.as_deref().unwrap_or("?"),
                s.images
            );
        }
    }
    Ok(())
}

fn print_info(file: &Path, i: &FileInfo) -> Result<(), Failure> {
    let mut kind = i.format.name().to_string();
    if let (Some(v), Some(f)) = (i.variant, i.flavor) {
        kind = format!("{kind} {v} ({})", f.name());
    }
    let triple = |a: [f64; 3]| format!("{} x {} x {}", a[0], a[1], a[2]);
    outln!("file     {}", file.display());
    outln!("format   {kind}");
    outln!("dims     {} x {} x {}", i.dims.x, i.dims.y, i.dims.z);
    outln!("voxel    {}", i.voxel);
    outln!("spacing  {}", i.spacing.map_or("unknown".into(), triple));
    if let Some(o) = i.origin {
        outln!("origin   {}", triple(o));
    }
    if let Some(c) = i.chunk {
        outln!("chunk    {} x {} x {}", c[0], c[1], c[2]);
    }
    if let Some((slope, inter)) = i.scaling {
        outln!("scaling  value = {slope} * stored + {inter} (not applied)");
    }
    if let Some(o) = i.metadata.orientation {
        let d = o
            .directions
            .map(|v| format!("({}, {}, {})", v[0], v[1], v[2]));
        outln!("axes     {} in {}", d.join(" "), o.space.name());
    }
    if let Some(d) = &i.dicom {
        outln!(
            "series   {} of {} (id {}), {} {}, {} files, {}",
            d.series_index,
            d.series_count,
            d.series_id,
            d.modality.as_deref().unwrap_or("?"),
            d.photometric,
            d.files,
            d.transfer_syntaxes.join(", ")
        );
    }
    outln!("bytes    {}", i.file_bytes);
    Ok(())
}

/// A progress bar on stderr when it is a terminal (hidden otherwise).
pub struct Progress(indicatif::ProgressBar);

impl Progress {
    /// A bar with a message; it shows once work has taken a moment.
    pub fn bar(msg: String) -> Self {
        let bar = indicatif::ProgressBar::new(0);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{msg} [{bar:40}] {percent:>3}% {elapsed_precise} eta {eta}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        bar.set_message(msg);
        Self(bar)
    }
    /// Sets done and total work.
    pub fn update(&self, done: u64, total: u64) {
        self.0.set_length(total);
        self.0.set_position(done);
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.0.finish_and_clear();
    }
}

/// A spinner on stderr when it is a terminal (indicatif hides it otherwise).
pub struct Spinner(indicatif::ProgressBar);

impl Spinner {
    /// Starts a spinner with a message.
    pub fn start(msg: String) -> Self {
        let bar = indicatif::ProgressBar::new_spinner();
        bar.set_message(msg);
        bar.enable_steady_tick(Duration::from_millis(120));
        Self(bar)
    }
}

impl Drop for Spinner {
    fn drop(&mut self) {
        self.0.finish_and_clear();
    }
}

#[cfg(test)]
mod tests {
    use super::parse_size;

    #[test]
    fn sizes_read_with_binary_suffixes() {
        assert_eq!(parse_size("0"), Some(0));
        assert_eq!(parse_size("4096"), Some(4096));
        assert_eq!(parse_size("256M"), Some(256 << 20));
        assert_eq!(parse_size("2g"), Some(2 << 30));
        assert_eq!(parse_size(" 3 KiB "), Some(3 << 10));
        assert_eq!(parse_size("1MB"), Some(1 << 20));
        for bad in ["", "x", "1.5G", "-1", "G", "99999999999999999999G"] {
            assert_eq!(parse_size(bad), None, "{bad}");
        }
    }
}
