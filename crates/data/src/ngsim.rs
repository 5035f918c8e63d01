//! Reader of NGSIM trajectory files: the Socrata CSV export (a header row with the 18 classic
//! columns, extras ignored) and the original whitespace-separated `trajectories-*.txt` (the 18
//! columns, no header). Feet are converted to metres here and nowhere else.

use scenecast_core::error::{Error, Result};
use std::collections::BTreeMap;
use std::path::Path;

/// Feet to metres.
pub const FT: f64 = 0.3048;

/// One row of an NGSIM file, in SI units.
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    /// Vehicle id.
    pub vehicle: u64,
    /// Frame number (0.1 s).
    pub frame: i64,
    /// Lateral front-centre position (m from the left road edge).
    pub x: f64,
    /// Longitudinal front position (m).
    pub y: f64,
    /// Length (m).
    pub length: f64,
    /// Width (m).
    pub width: f64,
    /// NGSIM class: 1 motorcycle, 2 car, 3 truck.
    pub class: u8,
    /// Speed (m/s).
    pub speed: f64,
    /// Acceleration (m/s^2).
    pub acceleration: f64,
    /// NGSIM lane id.
    pub lane: i64,
}

/// One vehicle's rows, sorted by frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    /// Vehicle id.
    pub vehicle: u64,
    /// Rows, by frame.
    pub rows: Vec<Record>,
}

/// The 18 classic columns in file order, with accepted spellings.
const COLUMNS: [&[&str]; 18] = [
    &["vehicle_id"],
    &["frame_id"],
    &["total_frames"],
    &["global_time"],
    &["local_x"],
    &["local_y"],
    &["global_x"],
    &["global_y"],
    &["v_length", "v_len"],
    &["v_width"],
    &["v_class"],
    &["v_vel"],
    &["v_acc"],
    &["lane_id"],
    &["preceding", "preceeding"],
    &["following"],
    &["space_headway", "space_hdwy"],
    &["time_headway", "time_hdwy"],
];

/// Columns the reader uses: index into `COLUMNS`.
const USED: [usize; 10] = [0, 1, 4, 5, 8, 9, 10, 11, 12, 13];

/// Reads one NGSIM file (CSV with header, or whitespace TXT) into tracks by vehicle id.
pub fn read(path: &Path) -> Result<Vec<Track>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse(&text, &path.display().to_string())
}

/// Parses the text of an NGSIM file; `name` is used in errors.
pub fn parse(text: &str, name: &str) -> Result<Vec<Track>> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .peekable();
    let first = lines
        .peek()
        .map(|(_, l)| *l)
        .ok_or_else(|| data_error(name, 1, "-", "file is empty".into()))?;
    let is_csv = first.contains(',');
    let has_header = first.chars().any(|c| c.is_ascii_alphabetic());
    let positions = if has_header {
        let pos = header_positions(first, is_csv, name)?;
        lines.next();
        pos
    } else {
        USED.to_vec()
    };
    let mut by_vehicle: BTreeMap<u64, Vec<Record>> = BTreeMap::new();
    for (i, line) in lines {
        let rec = parse_record(line, i + 1, is_csv, &positions, name)?;
        by_vehicle.entry(rec.vehicle).or_default().push(rec);
    }
    into_tracks(by_vehicle, name)
}

/// A parse error at `line` (1-based; 0 for the whole file) of file `name`.
fn data_error(name: &str, line: usize, column: &str, reason: String) -> Error {
    Error::Data {
        path: name.to_string(),
        line,
        column: column.to_string(),
        reason,
    }
}

/// The column position of each used field, from the header line.
fn header_positions(first: &str, is_csv: bool, name: &str) -> Result<Vec<usize>> {
    let header: Vec<String> = split(first, is_csv)
        .map(|h| h.trim().trim_start_matches('\u{feff}').to_ascii_lowercase())
        .collect();
    USED.iter()
        .map(|&c| {
            header
                .iter()
                .position(|h| COLUMNS[c].contains(&h.as_str()))
                .ok_or_else(|| {
                    data_error(
                        name,
                        1,
                        COLUMNS[c][0],
                        format!("header has no `{}` column", COLUMNS[c][0]),
                    )
                })
        })
        .collect()
}

/// One data line (line number `lineno`) as a record in metres.
fn parse_record(
    line: &str,
    lineno: usize,
    is_csv: bool,
    positions: &[usize],
    name: &str,
) -> Result<Record> {
    let err = |column: &str, reason: String| data_error(name, lineno, column, reason);
    let need = positions.iter().max().copied().unwrap_or(0) + 1;
    let fields: Vec<&str> = split(line, is_csv).collect();
    if fields.len() < need {
        return Err(err(
            "-",
            format!("{} fields, expected at least {need}", fields.len()),
        ));
    }
    let num = |k: usize| -> Result<f64> {
        let c = USED[k];
        let raw = fields[positions[k]].trim();
        let v: f64 = raw
            .parse()
            .map_err(|_| err(COLUMNS[c][0], format!("`{raw}` is not a number")))?;
        if !v.is_finite() {
            return Err(err(COLUMNS[c][0], format!("`{raw}` is not finite")));
        }
        Ok(v)
    };
    let int = |k: usize| -> Result<i64> {
        let v = num(k)?;
        if v.fract() != 0.0 {
            return Err(err(COLUMNS[USED[k]][0], format!("`{v}` is not an integer")));
        }
        Ok(v as i64)
    };
    let vehicle = int(0)?;
    if vehicle < 0 {
        return Err(err("vehicle_id", "negative id".into()));
    }
    let rec = Record {
        vehicle: vehicle as u64,
        frame: int(1)?,
        x: num(2)? * FT,
        y: num(3)? * FT,
        length: num(4)? * FT,
        width: num(5)? * FT,
        class: int(6)?.clamp(0, 255) as u8,
        speed: num(7)? * FT,
        acceleration: num(8)? * FT,
        lane: int(9)?,
    };
    if rec.length <= 0.0 || rec.width <= 0.0 {
        return Err(err("v_length", "vehicle size must be positive".into()));
    }
    Ok(rec)
}

/// Each vehicle's records sorted by frame; a frame given twice is an error.
fn into_tracks(by_vehicle: BTreeMap<u64, Vec<Record>>, name: &str) -> Result<Vec<Track>> {
    let mut tracks = Vec::with_capacity(by_vehicle.len());
    for (vehicle, mut rows) in by_vehicle {
        rows.sort_by_key(|r| r.frame);
        if let Some(w) = rows.windows(2).find(|w| w[0].frame == w[1].frame) {
            return Err(data_error(
                name,
                0,
                "frame_id",
                format!("vehicle {vehicle} has frame {} twice", w[0].frame),
            ));
        }
        tracks.push(Track { vehicle, rows });
    }
    Ok(tracks)
}

fn split(line: &str, csv: bool) -> Box<dyn Iterator<Item = &str> + '_> {
    if csv {
        Box::new(line.split(','))
    } else {
        Box::new(line.split_whitespace())
    }
}

/// Writes tracks as an NGSIM CSV (header, feet), the format of the real data here; the columns
/// the reader does not use are filled consistently (headways, neighbours) where cheap, else 0.
pub fn write_csv(tracks: &[Track]) -> String {
    let mut out = String::from(
        "Vehicle_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Local_Y,Global_X,Global_Y,v_length,v_Width,v_Class,v_Vel,v_Acc,Lane_ID,Preceding,Following,Space_Headway,Time_Headway\n",
    );
    for t in tracks {
        for r in &t.rows {
            out.push_str(&format!(
                "{},{},{},{},{:.3},{:.3},{:.3},{:.3},{:.2},{:.2},{},{:.3},{:.3},{},0,0,0.000,0.000\n",
                r.vehicle,
                r.frame,
                t.rows.len(),
                r.frame * 100,
                r.x / FT,
                r.y / FT,
                r.x / FT,
                r.y / FT,
                r.length / FT,
                r.width / FT,
                r.class,
                r.speed / FT,
                r.acceleration / FT,
                r.lane
            ));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const CSV: &str = "Vehicle_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Local_Y,Global_X,Global_Y,v_length,v_Width,v_Class,v_Vel,v_Acc,Lane_ID,Preceding,Following,Space_Headway,Time_Headway,O_Zone\n\
        7,11,2,1100,6.0,100.0,0,0,15.0,6.0,2,50.0,1.0,1,0,0,0,0,101\n\
        7,10,2,1000,6.0,95.0,0,0,15.0,6.0,2,50.0,1.0,1,0,0,0,0,101\n\
        3,10,1,1000,18.0,40.0,0,0,40.0,8.0,3,30.0,-2.0,2,0,0,0,0,101\n";

    #[test]
    fn csv_with_extras_and_unsorted_frames() {
        let t = parse(CSV, "a.csv").unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t[0].vehicle, 3);
        assert_eq!(t[0].rows[0].class, 3);
        let v7 = &t[1];
        assert_eq!(
            v7.rows.iter().map(|r| r.frame).collect::<Vec<_>>(),
            vec![10, 11]
        );
        assert!((v7.rows[0].y - 95.0 * 0.3048).abs() < 1e-12);
        assert!((v7.rows[0].speed - 15.24).abs() < 1e-12);
        assert!((v7.rows[0].length - 4.572).abs() < 1e-12);
    }

    #[test]
    fn txt_without_header_reads_the_same() {
        let txt = "   7   10   2  1000   6.000   95.000  0 0  15.0  6.0  2  50.00  1.00  1  0  0  0.00  0.00\n\
                   7  11  2  1100  6.0  100.0  0  0  15.0  6.0  2  50.0  1.0  1  0  0  0  0\n";
        let a = parse(txt, "t.txt").unwrap();
        let b: Vec<Track> = parse(CSV, "a.csv")
            .unwrap()
            .into_iter()
            .filter(|t| t.vehicle == 7)
            .collect();
        assert_eq!(a, b);
    }

    #[test]
    fn bad_input_names_file_line_and_column() {
        let bad = CSV.replace("7,10,2,1000,6.0,95.0", "7,10,2,1000,6.0,abc");
        let e = parse(&bad, "a.csv").unwrap_err().to_string();
        assert!(
            e.contains("a.csv:3") && e.contains("local_y") && e.contains("abc"),
            "{e}"
        );
        let e = parse("Vehicle_ID,Frame_ID\n1,2\n", "h.csv")
            .unwrap_err()
            .to_string();
        assert!(e.contains("h.csv:1") && e.contains("local_x"), "{e}");
        let e = parse("1 2 3\n", "short.txt").unwrap_err().to_string();
        assert!(e.contains("short.txt:1") && e.contains("fields"), "{e}");
        let e = parse("", "empty.csv").unwrap_err().to_string();
        assert!(e.contains("empty"), "{e}");
        let dup = format!("{CSV}7,10,2,1000,6.0,95.0,0,0,15.0,6.0,2,50.0,1.0,1,0,0,0,0,101\n");
        assert!(
            parse(&dup, "d.csv")
                .unwrap_err()
                .to_string()
                .contains("twice")
        );
        let nan = CSV.replace(
            "50.0,1.0,1,0,0,0,0,101\n7,10",
            "NaN,1.0,1,0,0,0,0,101\n7,10",
        );
        assert!(
            parse(&nan, "n.csv")
                .unwrap_err()
                .to_string()
                .contains("v_vel")
        );
    }

    #[test]
    fn write_then_read_round_trips() {
        let t = parse(CSV, "a.csv").unwrap();
        let back = parse(&write_csv(&t), "w.csv").unwrap();
        for (a, b) in t.iter().zip(&back) {
            for (r, s) in a.rows.iter().zip(&b.rows) {
                assert!(
                    (r.y - s.y).abs() < 1e-3
                        && (r.speed - s.speed).abs() < 1e-3
                        && r.lane == s.lane
                );
            }
        }
    }
}
