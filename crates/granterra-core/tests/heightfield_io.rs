//! Heightmap I/O: round trips through every format and every kind of bad input.

use std::path::{Path, PathBuf};

use granterra_core::heightfield::{
    Heightfield, HeightfieldError, LoadOptions, io::quantise_u16, load, save_npy, save_png16,
    save_tiff_f32,
};

/// A fresh scratch directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!("granterra-hf-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
    fn file(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Small deterministic generator for test data (xorshift64*).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn f32(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (self.next() >> 40) as f32 / (1u64 << 24) as f32 * (hi - lo)
    }
}

fn opts(range: [f32; 2]) -> LoadOptions {
    LoadOptions {
        cell_size_m: 0.5,
        height_range_m: range,
        scale_float_heights: false,
    }
}

// ------------------------------------------------------------ hand-made files

fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    let start = out.len();
    out.extend_from_slice(kind);
    out.extend_from_slice(data);
    let crc = crc32(&out[start..]);
    out.extend_from_slice(&crc.to_be_bytes());
}

/// A PNG with the given IHDR fields and `raw` (filter bytes included) stored uncompressed in a
/// zlib stream, so any bit depth and colour type can be crafted, valid or not.
fn png_bytes(width: u32, height: u32, bit_depth: u8, colour: u8, raw: &[u8]) -> Vec<u8> {
    let mut out = vec![0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&width.to_be_bytes());
    ihdr.extend_from_slice(&height.to_be_bytes());
    ihdr.extend_from_slice(&[bit_depth, colour, 0, 0, 0]);
    chunk(&mut out, b"IHDR", &ihdr);
    let mut z = vec![0x78, 0x01];
    let blocks: Vec<&[u8]> = if raw.is_empty() {
        vec![&[]]
    } else {
        raw.chunks(65535).collect()
    };
    for (i, block) in blocks.iter().enumerate() {
        z.push(u8::from(i + 1 == blocks.len()));
        let n = block.len() as u16;
        z.extend_from_slice(&n.to_le_bytes());
        z.extend_from_slice(&(!n).to_le_bytes());
        z.extend_from_slice(block);
    }
    let (mut a, mut b) = (1u32, 0u32);
    for &byte in raw {
        a = (a + u32::from(byte)) % 65521;
        b = (b + a) % 65521;
    }
    z.extend_from_slice(&((b << 16) | a).to_be_bytes());
    chunk(&mut out, b"IDAT", &z);
    chunk(&mut out, b"IEND", &[]);
    out
}

/// An `.npy` file exactly as numpy 1.x/2.x writes it (version 1.0, 64-byte aligned header).
fn npy_bytes(descr: &str, shape: &str, fortran: bool, data: &[u8]) -> Vec<u8> {
    let order = if fortran { "True" } else { "False" };
    let mut dict = format!("{{'descr': '{descr}', 'fortran_order': {order}, 'shape': {shape}, }}");
    while (10 + dict.len() + 1) % 64 != 0 {
        dict.push(' ');
    }
    dict.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out.extend_from_slice(data);
    out
}

fn f4(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn f8(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn write(path: &Path, bytes: &[u8]) -> PathBuf {
    std::fs::write(path, bytes).unwrap();
    path.to_owned()
}

/// Asserts a one-line message that names the file.
fn assert_names_file(err: &HeightfieldError, path: &Path) {
    let msg = err.to_string();
    assert!(!msg.contains('\n'), "multi-line message: {msg}");
    let name = path.file_name().unwrap().to_str().unwrap();
    assert!(msg.contains(name), "message does not name {name}: {msg}");
}

// ------------------------------------------------------------ round trips

#[test]
fn npy_float32_round_trip_is_bit_exact() {
    let dir = TempDir::new("npy-rt");
    let (w, d) = (37, 23);
    let mut rng = Rng(7);
    let mut data: Vec<f32> = (0..w * d).map(|_| rng.f32(-500.0, 3000.0)).collect();
    data[0] = f32::MIN_POSITIVE;
    data[1] = -0.0;
    data[2] = f32::MAX;
    let hf = Heightfield::from_vec(w, d, 0.5, data.clone()).unwrap();
    let p = dir.file("rt.npy");
    save_npy(&hf, &p).unwrap();
    let back = load(&p, &opts([0.0, 1.0])).unwrap();
    assert_eq!((back.width(), back.depth(), back.cell_size()), (w, d, 0.5));
    let bits = |v: &[f32]| v.iter().map(|h| h.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(back.data()), bits(&data));
    // The file is what numpy writes: aligned version 1.0 header, then the raw array.
    let bytes = std::fs::read(&p).unwrap();
    let header = npy_bytes("<f4", &format!("({d}, {w})"), false, &[]);
    assert_eq!(&bytes[..header.len()], &header[..]);
    assert_eq!(bytes.len(), header.len() + 4 * w * d);
}

#[test]
fn npy_layout_is_rows_along_z_and_f8_is_read() {
    let dir = TempDir::new("npy-f8");
    // A 3-row, 5-column array: value = 10 * row + column.
    let vals: Vec<f64> = (0..15)
        .map(|i| f64::from(10 * (i / 5) + i % 5) + 0.25)
        .collect();
    let p = write(
        &dir.file("a.npy"),
        &npy_bytes("<f8", "(3, 5)", false, &f8(&vals)),
    );
    let hf = load(&p, &opts([0.0, 1.0])).unwrap();
    assert_eq!((hf.width(), hf.depth()), (5, 3));
    assert_eq!(hf.get(4, 0), 4.25);
    assert_eq!(hf.get(1, 2), 21.25);
    // Optional scaling of floats onto the height range.
    let scaled = LoadOptions {
        scale_float_heights: true,
        ..opts([100.0, 102.0])
    };
    let hf = load(&p, &scaled).unwrap();
    assert_eq!(hf.get(1, 2), 100.0 + 21.25 * 2.0);
}

#[test]
fn png16_keeps_all_65536_levels() {
    let dir = TempDir::new("png16");
    let range = [-12.5f32, 47.5];
    // Every level exactly once, scrambled so neighbours differ.
    let levels: Vec<u16> = (0..65536u32)
        .map(|i| (i.wrapping_mul(40503) & 0xFFFF) as u16)
        .collect();
    let height = |v: u16| (-12.5f64 + f64::from(v) / 65535.0 * 60.0) as f32;
    let hf =
        Heightfield::from_vec(256, 256, 1.0, levels.iter().map(|&v| height(v)).collect()).unwrap();
    let p = dir.file("all.png");
    save_png16(&hf, &p, range).unwrap();

    // Decoded independently, the file holds exactly the levels.
    let img = image::open(&p).unwrap();
    let img = img.as_luma16().expect("a 16-bit greyscale PNG");
    assert_eq!(img.as_raw(), &levels);

    // Loaded, the heights are the levels mapped onto the range: 65536 distinct values.
    let back = load(&p, &opts(range)).unwrap();
    for (i, (&v, &h)) in levels.iter().zip(back.data()).enumerate() {
        assert_eq!(h, height(v), "sample {i}");
        assert_eq!(quantise_u16(h, range), v);
    }
    let mut distinct: Vec<u32> = back.data().iter().map(|h| h.to_bits()).collect();
    distinct.sort_unstable();
    distinct.dedup();
    assert_eq!(distinct.len(), 65536, "16-bit precision was lost");

    // Saving what was loaded writes the same file content again.
    let p2 = dir.file("again.png");
    save_png16(&back, &p2, range).unwrap();
    assert_eq!(
        image::open(&p2).unwrap().as_luma16().unwrap().as_raw(),
        &levels
    );
}

#[test]
fn png16_quantisation_error_is_half_a_level() {
    let dir = TempDir::new("png16-err");
    let range = [0.0f32, 60.0];
    let mut rng = Rng(99);
    let data: Vec<f32> = (0..64 * 48).map(|_| rng.f32(0.0, 60.0)).collect();
    let hf = Heightfield::from_vec(64, 48, 2.0, data.clone()).unwrap();
    let p = dir.file("q.png");
    save_png16(&hf, &p, range).unwrap();
    let back = load(&p, &opts(range)).unwrap();
    let half_level = 60.0 / 65535.0 / 2.0;
    for (a, b) in data.iter().zip(back.data()) {
        assert!((a - b).abs() <= half_level * 1.001, "{a} vs {b}");
    }
}

#[test]
fn png8_and_grey_alpha_map_onto_the_range() {
    let dir = TempDir::new("png8");
    let (w, h) = (16u32, 16u32);
    let px: Vec<u8> = (0..w * h).map(|i| i as u8).collect();
    let p = dir.file("eight.png");
    image::GrayImage::from_raw(w, h, px.clone())
        .unwrap()
        .save(&p)
        .unwrap();
    let hf = load(&p, &opts([10.0, 20.0])).unwrap();
    assert_eq!((hf.width(), hf.depth()), (16, 16));
    for (i, &v) in px.iter().enumerate() {
        let want = (10.0 + f64::from(v) / 255.0 * 10.0) as f32;
        assert_eq!(hf.data()[i], want);
    }
    assert_eq!(hf.get(0, 0), 10.0);
    assert_eq!(hf.get(15, 15), 20.0);
    assert_eq!(
        hf.get(3, 1),
        (10.0 + 19.0 / 255.0 * 10.0f64) as f32,
        "row 1 is z = 1"
    );

    // Grey + alpha: the alpha channel is ignored.
    let la: Vec<u8> = px.iter().flat_map(|&v| [v, 255 - v]).collect();
    let p = dir.file("la.png");
    image::ImageBuffer::<image::LumaA<u8>, _>::from_raw(w, h, la)
        .unwrap()
        .save(&p)
        .unwrap();
    let hf2 = load(&p, &opts([10.0, 20.0])).unwrap();
    assert_eq!(hf2.data(), hf.data());
}

#[test]
fn tiff_float32_round_trip_and_external_tiffs() {
    let dir = TempDir::new("tiff");
    let mut rng = Rng(3);
    let data: Vec<f32> = (0..40 * 30).map(|_| rng.f32(-100.0, 900.0)).collect();
    let hf = Heightfield::from_vec(40, 30, 1.0, data.clone()).unwrap();
    let p = dir.file("rt.tif");
    save_tiff_f32(&hf, &p).unwrap();
    let back = load(&p, &opts([0.0, 1.0])).unwrap();
    assert_eq!((back.width(), back.depth()), (40, 30));
    assert_eq!(back.data(), &data[..]);

    // A float64 TIFF written by the tiff crate directly, upper-case extension.
    let p64 = dir.file("f64.TIFF");
    let vals: Vec<f64> = (0..12).map(|i| f64::from(i) * 1.5).collect();
    {
        let f = std::fs::File::create(&p64).unwrap();
        let mut enc = tiff::encoder::TiffEncoder::new(f).unwrap();
        enc.write_image::<tiff::encoder::colortype::Gray64Float>(4, 3, &vals)
            .unwrap();
    }
    let hf = load(&p64, &opts([0.0, 1.0])).unwrap();
    assert_eq!((hf.width(), hf.depth()), (4, 3));
    assert_eq!(hf.get(3, 2), 16.5);

    // An unsigned 16-bit TIFF maps like a 16-bit PNG.
    let p16 = dir.file("u16.tiff");
    let levels: Vec<u16> = vec![0, 65535, 32768, 1, 2, 3];
    {
        let f = std::fs::File::create(&p16).unwrap();
        let mut enc = tiff::encoder::TiffEncoder::new(f).unwrap();
        enc.write_image::<tiff::encoder::colortype::Gray16>(3, 2, &levels)
            .unwrap();
    }
    let hf = load(&p16, &opts([0.0, 65535.0])).unwrap();
    assert_eq!(hf.data(), &[0.0, 65535.0, 32768.0, 1.0, 2.0, 3.0]);
}

#[test]
fn failed_writes_leave_the_target_alone() {
    let dir = TempDir::new("atomic");
    let hf = Heightfield::from_vec(2, 2, 1.0, vec![1.0, 2.0, 3.0, 4.0]).unwrap();
    // The target is a directory: the rename fails; it must survive and no temporary remain.
    let target = dir.file("taken.npy");
    std::fs::create_dir(&target).unwrap();
    std::fs::write(target.join("keep.txt"), b"user data").unwrap();
    let err = save_npy(&hf, &target).unwrap_err();
    assert!(matches!(err, HeightfieldError::Io { .. }), "{err}");
    assert_names_file(&err, &target);
    assert_eq!(
        std::fs::read(target.join("keep.txt")).unwrap(),
        b"user data"
    );
    let left: Vec<_> = std::fs::read_dir(&dir.0).unwrap().collect();
    assert_eq!(left.len(), 1, "a temporary file was left behind");

    // An invalid range fails before anything is written; the old file stays.
    let p = dir.file("old.png");
    std::fs::write(&p, b"previous content").unwrap();
    let err = save_png16(&hf, &p, [5.0, 5.0]).unwrap_err();
    assert!(matches!(
        err,
        HeightfieldError::InvalidOption {
            field: "height_range_m",
            ..
        }
    ));
    assert_eq!(std::fs::read(&p).unwrap(), b"previous content");

    // A missing parent folder is an I/O error naming the file.
    let p = dir.file("no/such/dir/out.npy");
    let err = save_npy(&hf, &p).unwrap_err();
    assert_names_file(&err, &p);

    // A successful save replaces an existing file completely.
    let p = dir.file("over.npy");
    std::fs::write(&p, vec![0xAAu8; 10_000]).unwrap();
    save_npy(&hf, &p).unwrap();
    assert_eq!(std::fs::metadata(&p).unwrap().len(), 128 + 16);
    assert_eq!(load(&p, &opts([0.0, 1.0])).unwrap().data(), hf.data());
}

// ------------------------------------------------------------ bad input

#[test]
fn corrupt_and_truncated_pngs_are_decode_errors() {
    let dir = TempDir::new("png-bad");
    let good = dir.file("good.png");
    let px: Vec<u16> = (0..64 * 64).map(|i| (i * 13) as u16).collect();
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(64, 64, px)
        .unwrap()
        .save(&good)
        .unwrap();
    let bytes = std::fs::read(&good).unwrap();
    assert!(load(&good, &opts([0.0, 1.0])).is_ok());

    let cases = [
        ("truncated-header.png", bytes[..20].to_vec()),
        ("truncated-data.png", bytes[..bytes.len() / 2].to_vec()),
        ("no-iend.png", bytes[..bytes.len() - 12].to_vec()),
        ("empty.png", Vec::new()),
        (
            "text.png",
            b"this is not an image at all, just text".to_vec(),
        ),
        ("corrupt-idat.png", {
            let mut b = bytes.clone();
            let n = b.len();
            for v in &mut b[60..n - 20] {
                *v ^= 0x5A;
            }
            b
        }),
    ];
    for (name, content) in cases {
        let p = write(&dir.file(name), &content);
        match load(&p, &opts([0.0, 1.0])) {
            Err(e @ HeightfieldError::Decode { .. }) => assert_names_file(&e, &p),
            other => panic!("{name}: expected a decode error, got {other:?}"),
        }
    }
}

#[test]
fn unsupported_pngs_are_refused_from_the_header() {
    let dir = TempDir::new("png-unsup");
    // (bit depth, colour type) pairs that are valid PNG but not read.
    let cases = [
        (4u8, 0u8, "bit depth 4"),
        (1, 0, "bit depth 1"),
        (2, 0, "bit depth 2"),
        (8, 2, "colour type 2"),
        (16, 2, "colour type 2"),
        (8, 3, "colour type 3"),
        (8, 6, "colour type 6"),
        (16, 6, "colour type 6"),
    ];
    for (depth, colour, words) in cases {
        let bpp = match colour {
            2 => 3,
            6 => 4,
            _ => 1,
        } * usize::from(depth.max(8))
            / 8;
        let raw: Vec<u8> = (0..4)
            .flat_map(|_| {
                let mut row = vec![0u8];
                row.extend(vec![7u8; 4 * bpp]);
                row
            })
            .collect();
        let name = format!("d{depth}-c{colour}.png");
        let p = write(&dir.file(&name), &png_bytes(4, 4, depth, colour, &raw));
        match load(&p, &opts([0.0, 1.0])) {
            Err(e @ HeightfieldError::Unsupported { .. }) => {
                assert_names_file(&e, &p);
                assert!(e.to_string().contains(words), "{e}");
            }
            other => panic!("{name}: expected unsupported, got {other:?}"),
        }
    }
    // The hand-made writer itself is sound: an 8-bit grey image through it loads.
    let raw: Vec<u8> = (0..3)
        .flat_map(|z| [0u8, z * 10, z * 10 + 1, z * 10 + 2])
        .collect();
    let p = write(&dir.file("ok.png"), &png_bytes(3, 3, 8, 0, &raw));
    let hf = load(&p, &opts([0.0, 255.0])).unwrap();
    assert_eq!(hf.get(2, 2), 22.0);
}

#[test]
fn bad_sizes_are_refused_before_allocating() {
    let dir = TempDir::new("sizes");
    let one = [0u8, 9];
    let cases: Vec<(&str, Vec<u8>, u64, u64)> = vec![
        ("zero-width.png", png_bytes(0, 8, 8, 0, &[]), 0, 8),
        ("zero-height.png", png_bytes(8, 0, 16, 0, &[]), 8, 0),
        ("one.png", png_bytes(1, 1, 8, 0, &one), 1, 1),
        (
            "strip.png",
            png_bytes(1, 40, 8, 0, &[0u8, 1].repeat(40)),
            1,
            40,
        ),
        // Claims 100000 x 100000 16-bit samples (20 GB) with a handful of bytes behind it.
        (
            "absurd.png",
            png_bytes(100_000, 100_000, 16, 0, &[0u8; 64]),
            100_000,
            100_000,
        ),
        (
            "wide.png",
            png_bytes(70_000, 2, 8, 0, &[0u8; 64]),
            70_000,
            2,
        ),
        (
            "absurd.npy",
            npy_bytes("<f4", "(100000, 100000)", false, &f4(&[1.0; 16])),
            100_000,
            100_000,
        ),
        ("zero.npy", npy_bytes("<f4", "(0, 5)", false, &[]), 5, 0),
        (
            "one.npy",
            npy_bytes("<f8", "(1, 1)", false, &f8(&[1.0])),
            1,
            1,
        ),
        (
            "too-many.npy",
            npy_bytes("<f4", "(20000, 20000)", false, &[]),
            20_000,
            20_000,
        ),
    ];
    for (name, bytes, w, d) in cases {
        let p = write(&dir.file(name), &bytes);
        match load(&p, &opts([0.0, 1.0])) {
            Err(e @ HeightfieldError::FileSize { width, depth, .. }) => {
                assert_eq!((width, depth), (w, d), "{name}");
                assert_names_file(&e, &p);
            }
            other => panic!("{name}: expected a size error, got {other:?}"),
        }
    }
    // A 1 x 1 PNG from a real encoder too.
    let p = dir.file("real-one.png");
    image::GrayImage::from_raw(1, 1, vec![3])
        .unwrap()
        .save(&p)
        .unwrap();
    assert!(matches!(
        load(&p, &opts([0.0, 1.0])),
        Err(HeightfieldError::FileSize { .. })
    ));
}

#[test]
fn non_finite_heights_are_refused_with_their_sample() {
    let dir = TempDir::new("nonfinite");
    let mut vals = vec![1.0f32; 12];
    vals[7] = f32::NAN; // row 1, column 3 of a 3 x 4 array
    let p = write(
        &dir.file("nan.npy"),
        &npy_bytes("<f4", "(3, 4)", false, &f4(&vals)),
    );
    match load(&p, &opts([0.0, 1.0])) {
        Err(e @ HeightfieldError::FileNonFinite { x: 3, z: 1, .. }) => assert_names_file(&e, &p),
        other => panic!("expected NaN at (3, 1), got {other:?}"),
    }
    let mut vals = vec![1.0f64; 12];
    vals[10] = f64::NEG_INFINITY;
    let p = write(
        &dir.file("inf.npy"),
        &npy_bytes("<f8", "(3, 4)", false, &f8(&vals)),
    );
    assert!(matches!(
        load(&p, &opts([0.0, 1.0])),
        Err(HeightfieldError::FileNonFinite { x: 2, z: 2, .. })
    ));
    // A finite f64 beyond the range of f32 would become infinite.
    let mut vals = vec![1.0f64; 12];
    vals[0] = 1e300;
    let p = write(
        &dir.file("huge.npy"),
        &npy_bytes("<f8", "(3, 4)", false, &f8(&vals)),
    );
    assert!(matches!(
        load(&p, &opts([0.0, 1.0])),
        Err(HeightfieldError::FileNonFinite { x: 0, z: 0, .. })
    ));
    // NaN in a float TIFF.
    let p = dir.file("nan.tif");
    {
        let f = std::fs::File::create(&p).unwrap();
        let mut enc = tiff::encoder::TiffEncoder::new(f).unwrap();
        let mut v = vec![0.5f32; 6];
        v[4] = f32::INFINITY;
        enc.write_image::<tiff::encoder::colortype::Gray32Float>(3, 2, &v)
            .unwrap();
    }
    match load(&p, &opts([0.0, 1.0])) {
        Err(e @ HeightfieldError::FileNonFinite { x: 1, z: 1, .. }) => assert_names_file(&e, &p),
        other => panic!("expected inf at (1, 1), got {other:?}"),
    }
}

#[test]
fn malformed_and_unsupported_npy_files() {
    let dir = TempDir::new("npy-bad");
    let data = f4(&[0.0; 12]);
    let decode_cases: Vec<(&str, Vec<u8>)> = vec![
        (
            "truncated.npy",
            npy_bytes("<f4", "(3, 4)", false, &data[..40]),
        ),
        (
            "trailing.npy",
            npy_bytes("<f4", "(3, 4)", false, &[data.clone(), vec![0; 4]].concat()),
        ),
        (
            "magic.npy",
            b"\x93NUMPX\x01\x00\x10\x00{'descr': '<f4'}".to_vec(),
        ),
        ("short.npy", b"\x93NUM".to_vec()),
        (
            "header-cut.npy",
            npy_bytes("<f4", "(3, 4)", false, &data)[..40].to_vec(),
        ),
        ("garbled.npy", npy_bytes("<f4", "(3, four)", false, &data)),
        ("negative.npy", npy_bytes("<f4", "(-3, 4)", false, &data)),
    ];
    for (name, bytes) in decode_cases {
        let p = write(&dir.file(name), &bytes);
        match load(&p, &opts([0.0, 1.0])) {
            Err(e @ HeightfieldError::Decode { .. }) => assert_names_file(&e, &p),
            other => panic!("{name}: expected a decode error, got {other:?}"),
        }
    }
    let unsupported_cases: Vec<(&str, Vec<u8>)> = vec![
        ("int.npy", npy_bytes("<i4", "(3, 4)", false, &data)),
        ("big-endian.npy", npy_bytes(">f4", "(3, 4)", false, &data)),
        ("fortran.npy", npy_bytes("<f4", "(3, 4)", true, &data)),
        ("one-d.npy", npy_bytes("<f4", "(12,)", false, &data)),
        ("three-d.npy", npy_bytes("<f4", "(2, 2, 3)", false, &data)),
    ];
    for (name, bytes) in unsupported_cases {
        let p = write(&dir.file(name), &bytes);
        match load(&p, &opts([0.0, 1.0])) {
            Err(e @ HeightfieldError::Unsupported { .. }) => assert_names_file(&e, &p),
            other => panic!("{name}: expected unsupported, got {other:?}"),
        }
    }
}

#[test]
fn missing_files_unknown_extensions_and_bad_options() {
    let dir = TempDir::new("missing");
    for name in ["none.png", "none.tif", "none.npy"] {
        let p = dir.file(name);
        match load(&p, &opts([0.0, 1.0])) {
            Err(e @ HeightfieldError::NotFound { .. }) => assert_names_file(&e, &p),
            other => panic!("{name}: expected not found, got {other:?}"),
        }
    }
    let folder = dir.file("folder.npy");
    std::fs::create_dir(&folder).unwrap();
    match load(&folder, &opts([0.0, 1.0])) {
        Err(e @ HeightfieldError::Io { .. }) => {
            assert_names_file(&e, &folder);
            assert!(e.to_string().contains("directory"), "{e}");
        }
        other => panic!("a directory: expected an I/O error, got {other:?}"),
    }
    for name in ["terrain.jpg", "terrain", "terrain.png.bak"] {
        let p = write(&dir.file(name), b"whatever");
        match load(&p, &opts([0.0, 1.0])) {
            Err(e @ HeightfieldError::UnknownExtension { .. }) => assert_names_file(&e, &p),
            other => panic!("{name}: expected unknown extension, got {other:?}"),
        }
    }
    let p = dir.file("x.png");
    let bad_range = opts([2.0, 1.0]);
    assert!(matches!(
        load(&p, &bad_range),
        Err(HeightfieldError::InvalidOption {
            field: "height_range_m",
            ..
        })
    ));
    let bad_cell = LoadOptions {
        cell_size_m: 0.0,
        ..opts([0.0, 1.0])
    };
    assert!(matches!(
        load(&p, &bad_cell),
        Err(HeightfieldError::InvalidOption {
            field: "cell_size_m",
            ..
        })
    ));
    // A TIFF that is RGB is refused; a TIFF that is garbage is a decode error.
    let p = dir.file("rgb.tif");
    {
        let f = std::fs::File::create(&p).unwrap();
        let mut enc = tiff::encoder::TiffEncoder::new(f).unwrap();
        enc.write_image::<tiff::encoder::colortype::RGB8>(2, 2, &[0u8; 12])
            .unwrap();
    }
    assert!(matches!(
        load(&p, &opts([0.0, 1.0])),
        Err(HeightfieldError::Unsupported { .. })
    ));
    let p = write(&dir.file("junk.tiff"), b"II*\0garbage");
    assert!(matches!(
        load(&p, &opts([0.0, 1.0])),
        Err(HeightfieldError::Decode { .. })
    ));
}

#[test]
fn load_options_deserialise_with_defaults() {
    let o: LoadOptions = toml::from_str("height_range_m = [0.0, 8.0]").unwrap();
    assert_eq!(
        o,
        LoadOptions {
            height_range_m: [0.0, 8.0],
            ..LoadOptions::default()
        }
    );
    let err = toml::from_str::<LoadOptions>("cell_size = 2.0").unwrap_err();
    assert!(err.to_string().contains("cell_size"), "{err}");
}
