//! The CommonRoad XML files as plain data: a scenario (`<commonRoad>`, versions 2018b and 2020a)
//! with its lanelets, dynamic obstacles and planning problems, and a solution
//! (`<CommonRoadSolution>`) with the ego's trajectory. Every error names the file, the line and
//! the element.

use scenecast_core::error::{Error, Result};
use std::path::Path;

/// The scenario format versions read.
pub const VERSIONS: [&str; 2] = ["2018b", "2020a"];

/// One lanelet: its bounds in driving direction and its links.
#[derive(Debug, Clone, PartialEq)]
pub struct Lanelet {
    /// Lanelet id.
    pub id: i64,
    /// Left bound, in driving direction.
    pub left: Vec<[f64; 2]>,
    /// Right bound.
    pub right: Vec<[f64; 2]>,
    /// The lanelet to the left driving the same way, if the map says so.
    pub adjacent_left: Option<i64>,
    /// The one to the right.
    pub adjacent_right: Option<i64>,
    /// Lanelets before it.
    pub predecessors: Vec<i64>,
    /// Lanelets after it.
    pub successors: Vec<i64>,
}

/// One state of a trajectory, in map coordinates; `step` counts the file's time steps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct State {
    /// Time step.
    pub step: i64,
    /// Position of the vehicle's centre (m).
    pub x: f64,
    /// Position (m).
    pub y: f64,
    /// Heading (rad), if given.
    pub orientation: Option<f64>,
    /// Speed (m/s), if given.
    pub velocity: Option<f64>,
    /// Acceleration (m/s^2), if given.
    pub acceleration: Option<f64>,
}

/// A dynamic obstacle with its recorded states, sorted by step.
#[derive(Debug, Clone, PartialEq)]
pub struct Obstacle {
    /// Obstacle id.
    pub id: u64,
    /// Its `type` (car, truck, ...).
    pub kind: String,
    /// Length (m).
    pub length: f64,
    /// Width (m).
    pub width: f64,
    /// States, initial state first.
    pub states: Vec<State>,
}

/// A scenario file.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// The file, for messages.
    pub path: String,
    /// `benchmarkID`.
    pub benchmark_id: String,
    /// `commonRoadVersion`.
    pub version: String,
    /// `timeStepSize` as declared (s).
    pub time_step: f64,
    /// Who made it: the header's `source`, `author` and `affiliation`, for the road file.
    pub attribution: String,
    /// The lanelets.
    pub lanelets: Vec<Lanelet>,
    /// The dynamic obstacles.
    pub obstacles: Vec<Obstacle>,
    /// Planning problems: (id, initial state of the ego).
    pub planning_problems: Vec<(i64, State)>,
}

/// A solution file: the ego's trajectory for one planning problem.
#[derive(Debug, Clone)]
pub struct Solution {
    /// The file, for messages.
    pub path: String,
    /// The scenario's benchmark id (the solution's `benchmark_id` without model and cost parts).
    pub scenario: String,
    /// CommonRoad vehicle type of the solution (1 Ford Escort, 2 BMW 320i, 3 VW Vanagon), if
    /// its id names one.
    pub vehicle_type: Option<u8>,
    /// The planning problem it solves.
    pub planning_problem: i64,
    /// The ego's states.
    pub states: Vec<State>,
}

/// A file read: a scenario or a solution.
#[derive(Debug, Clone)]
pub enum File {
    /// `<commonRoad>`.
    Scenario(Scenario),
    /// `<CommonRoadSolution>`.
    Solution(Solution),
}

/// Reads one CommonRoad XML file.
pub fn read(path: &Path) -> Result<File> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse(&text, &path.display().to_string())
}

/// Parses the text of a CommonRoad XML file; `name` is used in errors.
pub fn parse(text: &str, name: &str) -> Result<File> {
    let doc = roxmltree::Document::parse(text).map_err(|e| {
        let p = e.pos();
        Error::Data {
            path: name.into(),
            line: p.row as usize,
            column: "xml".into(),
            reason: format!("malformed XML: {e}"),
        }
    })?;
    let x = Xml { doc: &doc, name };
    let root = doc.root_element();
    match root.tag_name().name() {
        "commonRoad" => x.scenario(root).map(File::Scenario),
        "CommonRoadSolution" => x.solution(root).map(File::Solution),
        other => Err(x.bad(
            root,
            format!("not a CommonRoad scenario or solution (root element `{other}`)"),
        )),
    }
}

type Node<'a, 'i> = roxmltree::Node<'a, 'i>;

/// The document being read, for element paths and lines in errors.
struct Xml<'a, 'i> {
    doc: &'a roxmltree::Document<'i>,
    name: &'a str,
}

impl<'a, 'i> Xml<'a, 'i> {
    /// An error at element `n`: its line and its path from the root (`dynamicObstacle[id=5]/...`).
    fn bad(&self, n: Node, reason: String) -> Error {
        let mut parts: Vec<String> = n
            .ancestors()
            .filter(|a| a.is_element())
            .map(|a| match a.attribute("id") {
                Some(id) => format!("{}[id={id}]", a.tag_name().name()),
                None => a.tag_name().name().to_string(),
            })
            .collect();
        parts.reverse();
        Error::Data {
            path: self.name.into(),
            line: self.doc.text_pos_at(n.range().start).row as usize,
            column: parts.join("/"),
            reason,
        }
    }

    fn child(&self, n: Node<'a, 'i>, tag: &str) -> Option<Node<'a, 'i>> {
        n.children().find(|c| c.has_tag_name(tag))
    }

    fn need(&self, n: Node<'a, 'i>, tag: &str) -> Result<Node<'a, 'i>> {
        self.child(n, tag)
            .ok_or_else(|| self.bad(n, format!("missing `<{tag}>`")))
    }

    /// The finite number in element `n`'s text.
    fn number(&self, n: Node) -> Result<f64> {
        let t = n.text().unwrap_or("").trim();
        t.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| self.bad(n, format!("`{t}` is not a finite number")))
    }

    fn child_number(&self, n: Node<'a, 'i>, tag: &str) -> Result<f64> {
        self.number(self.need(n, tag)?)
    }

    /// An `<exact>` value, or the middle of an `<intervalStart>`/`<intervalEnd>` pair.
    fn value(&self, n: Node<'a, 'i>) -> Result<f64> {
        if let Some(e) = self.child(n, "exact") {
            return self.number(e);
        }
        match (self.child(n, "intervalStart"), self.child(n, "intervalEnd")) {
            (Some(a), Some(b)) => Ok(0.5 * (self.number(a)? + self.number(b)?)),
            // The 2018b solutions and some tools write the number directly.
            _ => self.number(n),
        }
    }

    fn optional_value(&self, n: Node<'a, 'i>, tag: &str) -> Result<Option<f64>> {
        self.child(n, tag).map(|c| self.value(c)).transpose()
    }

    fn attribute_id(&self, n: Node) -> Result<i64> {
        let raw = n.attribute("id").unwrap_or("");
        raw.parse()
            .map_err(|_| self.bad(n, format!("`id` must be an integer, got `{raw}`")))
    }

    fn reference(&self, n: Node) -> Result<i64> {
        let raw = n.attribute("ref").unwrap_or("");
        raw.parse()
            .map_err(|_| self.bad(n, format!("`ref` must be a lanelet id, got `{raw}`")))
    }

    fn point(&self, n: Node<'a, 'i>) -> Result<[f64; 2]> {
        Ok([self.child_number(n, "x")?, self.child_number(n, "y")?])
    }

    fn scenario(&self, root: Node<'a, 'i>) -> Result<Scenario> {
        let version = root.attribute("commonRoadVersion").unwrap_or("");
        if !VERSIONS.contains(&version) {
            return Err(self.bad(
                root,
                format!(
                    "unknown commonRoadVersion `{version}` (this reader knows {})",
                    VERSIONS.join(" and ")
                ),
            ));
        }
        let benchmark_id = root
            .attribute("benchmarkID")
            .ok_or_else(|| self.bad(root, "missing `benchmarkID`".into()))?
            .to_string();
        let step_raw = root.attribute("timeStepSize").unwrap_or("");
        let time_step = step_raw
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && *v > 0.0)
            .ok_or_else(|| {
                self.bad(
                    root,
                    format!("`timeStepSize` must be a positive number, got `{step_raw}`"),
                )
            })?;
        let attribution = ["source", "author", "affiliation"]
            .iter()
            .filter_map(|k| Some(format!("{k}: {}", root.attribute(*k)?)))
            .collect::<Vec<_>>()
            .join("; ");
        let mut lanelets = Vec::new();
        let mut obstacles = Vec::new();
        let mut planning_problems = Vec::new();
        for n in root.children().filter(|c| c.is_element()) {
            match n.tag_name().name() {
                "lanelet" => lanelets.push(self.lanelet(n)?),
                "dynamicObstacle" => obstacles.push(self.obstacle(n)?),
                // 2018b: one `<obstacle>` element whose `<role>` says static or dynamic.
                "obstacle" => {
                    let role = self.child(n, "role").and_then(|r| r.text()).unwrap_or("");
                    if role.trim() == "dynamic" {
                        obstacles.push(self.obstacle(n)?);
                    }
                }
                "planningProblem" => {
                    let id = self.attribute_id(n)?;
                    let init = self.need(n, "initialState")?;
                    planning_problems.push((id, self.state(init, Some(0))?));
                }
                _ => {}
            }
        }
        if lanelets.is_empty() {
            return Err(self.bad(root, "the road has no `<lanelet>`".into()));
        }
        Ok(Scenario {
            path: self.name.into(),
            benchmark_id,
            version: version.into(),
            time_step,
            attribution,
            lanelets,
            obstacles,
            planning_problems,
        })
    }

    fn lanelet(&self, n: Node<'a, 'i>) -> Result<Lanelet> {
        let id = self.attribute_id(n)?;
        let bound = |tag: &str| -> Result<Vec<[f64; 2]>> {
            let b = self.need(n, tag)?;
            let pts = b
                .children()
                .filter(|c| c.has_tag_name("point"))
                .map(|p| self.point(p))
                .collect::<Result<Vec<_>>>()?;
            if pts.len() < 2 {
                return Err(self.bad(b, "a bound needs at least two points".into()));
            }
            Ok(pts)
        };
        let adjacent = |tag: &str| -> Result<Option<i64>> {
            match self.child(n, tag) {
                // Only a neighbour driving the same way is part of this carriageway.
                Some(a) if a.attribute("drivingDir") != Some("opposite") => {
                    Ok(Some(self.reference(a)?))
                }
                _ => Ok(None),
            }
        };
        let links = |tag: &str| -> Result<Vec<i64>> {
            n.children()
                .filter(|c| c.has_tag_name(tag))
                .map(|c| self.reference(c))
                .collect()
        };
        Ok(Lanelet {
            id,
            left: bound("leftBound")?,
            right: bound("rightBound")?,
            adjacent_left: adjacent("adjacentLeft")?,
            adjacent_right: adjacent("adjacentRight")?,
            predecessors: links("predecessor")?,
            successors: links("successor")?,
        })
    }

    fn obstacle(&self, n: Node<'a, 'i>) -> Result<Obstacle> {
        let raw = n.attribute("id").unwrap_or("");
        let id: u64 = raw.parse().map_err(|_| {
            self.bad(
                n,
                format!("`id` must be a non-negative integer, got `{raw}`"),
            )
        })?;
        let kind = self
            .child(n, "type")
            .and_then(|t| t.text())
            .unwrap_or("unknown")
            .trim()
            .to_string();
        let shape = self.need(n, "shape")?;
        let rect = self
            .child(shape, "rectangle")
            .ok_or_else(|| self.bad(shape, "only rectangular vehicle shapes are read".into()))?;
        let (length, width) = (
            self.child_number(rect, "length")?,
            self.child_number(rect, "width")?,
        );
        if length <= 0.0 || width <= 0.0 {
            return Err(self.bad(rect, "length and width must be positive".into()));
        }
        // A vehicle TUM saw only at one step comes with its initial state alone: one row.
        let init = self.child(n, "initialState");
        let trajectory = self.child(n, "trajectory");
        if init.is_none() && trajectory.is_none() {
            return Err(self.bad(
                n,
                "a dynamic obstacle without a `<trajectory>` or `<initialState>`: its motion is \
                 not recorded"
                    .into(),
            ));
        }
        let mut states = Vec::new();
        if let Some(init) = init {
            states.push(self.state(init, None)?);
        }
        for s in trajectory
            .into_iter()
            .flat_map(|t| t.children())
            .filter(|c| c.has_tag_name("state"))
        {
            states.push(self.state(s, None)?);
        }
        states.sort_by_key(|s| s.step);
        if let Some(w) = states.windows(2).find(|w| w[0].step == w[1].step) {
            return Err(self.bad(
                trajectory.unwrap_or(n),
                format!("time step {} is given twice", w[0].step),
            ));
        }
        Ok(Obstacle {
            id,
            kind,
            length,
            width,
            states,
        })
    }

    /// A scenario state (`<time><exact>`, `<position><point>`, `<orientation>`, ...); the
    /// planning problem's initial state may leave its time out (`default_step`).
    fn state(&self, n: Node<'a, 'i>, default_step: Option<i64>) -> Result<State> {
        let step = match (self.child(n, "time"), default_step) {
            (Some(t), _) => self.step(t)?,
            (None, Some(s)) => s,
            (None, None) => return Err(self.bad(n, "missing `<time>`".into())),
        };
        let pos = self.need(n, "position")?;
        let point = self.child(pos, "point").ok_or_else(|| {
            self.bad(
                pos,
                "the position must be a `<point>` (a recorded state, not a region)".into(),
            )
        })?;
        let [x, y] = self.point(point)?;
        Ok(State {
            step,
            x,
            y,
            orientation: self.optional_value(n, "orientation")?,
            velocity: self.optional_value(n, "velocity")?,
            acceleration: self.optional_value(n, "acceleration")?,
        })
    }

    /// A time step: an integer `<exact>` (scenarios) or the element's own integer (solutions).
    fn step(&self, t: Node<'a, 'i>) -> Result<i64> {
        let v = match self.child(t, "exact") {
            Some(e) => self.number(e)?,
            None => self.number(t)?,
        };
        if v.fract() != 0.0 {
            return Err(self.bad(t, format!("time step `{v}` is not an integer")));
        }
        Ok(v as i64)
    }

    fn solution(&self, root: Node<'a, 'i>) -> Result<Solution> {
        let id = root.attribute("benchmark_id").unwrap_or("");
        // `KS1:TR2:DEU_LocationALower26-1_260_T-75:2020a`: vehicle model and type, cost
        // function, scenario, version.
        let parts: Vec<&str> = id.split(':').collect();
        let scenario = match parts.as_slice() {
            [_, _, scenario, _] | [_, _, scenario] => scenario.to_string(),
            _ => {
                return Err(self.bad(
                    root,
                    format!("`benchmark_id` `{id}` is not MODEL:COST:SCENARIO:VERSION"),
                ));
            }
        };
        let vehicle_type = parts[0]
            .trim_start_matches(|c: char| c.is_ascii_alphabetic())
            .parse()
            .ok();
        let traj = root
            .children()
            .find(|c| c.is_element() && c.tag_name().name().ends_with("Trajectory"))
            .ok_or_else(|| self.bad(root, "no `<...Trajectory>` element".into()))?;
        let raw = traj.attribute("planningProblem").unwrap_or("");
        let planning_problem = raw.parse().map_err(|_| {
            self.bad(
                traj,
                format!("`planningProblem` must be an integer, got `{raw}`"),
            )
        })?;
        let mut states = traj
            .children()
            .filter(|c| c.is_element())
            .map(|s| self.solution_state(s))
            .collect::<Result<Vec<_>>>()?;
        states.sort_by_key(|s| s.step);
        Ok(Solution {
            path: self.name.into(),
            scenario,
            vehicle_type,
            planning_problem,
            states,
        })
    }

    /// A solution state (`<ksState>`, `<stState>`, `<mbState>`, `<pmState>`): plain numbers.
    fn solution_state(&self, s: Node<'a, 'i>) -> Result<State> {
        let num = |tag: &str| self.child(s, tag).map(|c| self.number(c)).transpose();
        let step = self.step(self.need(s, "time")?)?;
        let (x, y) = (self.child_number(s, "x")?, self.child_number(s, "y")?);
        let (mut velocity, mut orientation) = (num("velocity")?, num("orientation")?);
        // The point-mass model gives a velocity vector instead.
        if let (None, Some(vx), Some(vy)) = (velocity, num("xVelocity")?, num("yVelocity")?) {
            velocity = Some(vx.hypot(vy));
            orientation = orientation.or(Some(vy.atan2(vx)));
        }
        Ok(State {
            step,
            x,
            y,
            orientation,
            velocity,
            acceleration: num("acceleration")?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SCENARIO: &str = r#"<?xml version="1.0"?>
<commonRoad commonRoadVersion="2020a" benchmarkID="DEU_Test-1_1_T-1" timeStepSize="0.1">
  <lanelet id="1">
    <leftBound><point><x>0</x><y>0</y></point><point><x>100</x><y>0</y></point></leftBound>
    <rightBound><point><x>0</x><y>-3.5</y></point><point><x>100</x><y>-3.5</y></point></rightBound>
    <adjacentRight ref="2" drivingDir="same"/>
  </lanelet>
  <lanelet id="2">
    <leftBound><point><x>0</x><y>-3.5</y></point><point><x>100</x><y>-3.5</y></point></leftBound>
    <rightBound><point><x>0</x><y>-7</y></point><point><x>100</x><y>-7</y></point></rightBound>
    <adjacentLeft ref="1" drivingDir="same"/>
    <successor ref="3"/>
  </lanelet>
  <dynamicObstacle id="7">
    <type>truck</type>
    <shape><rectangle><length>12</length><width>2.5</width></rectangle></shape>
    <initialState>
      <time><exact>0</exact></time>
      <position><point><x>10</x><y>-1.7</y></point></position>
      <orientation><exact>0</exact></orientation>
      <velocity><exact>20</exact></velocity>
    </initialState>
    <trajectory>
      <state>
        <time><exact>1</exact></time>
        <position><point><x>12</x><y>-1.7</y></point></position>
        <orientation><intervalStart>-0.1</intervalStart><intervalEnd>0.1</intervalEnd></orientation>
        <velocity><exact>20</exact></velocity>
      </state>
    </trajectory>
  </dynamicObstacle>
  <planningProblem id="100">
    <initialState>
      <time><exact>0</exact></time>
      <position><point><x>5</x><y>-5</y></point></position>
    </initialState>
  </planningProblem>
</commonRoad>"#;

    #[test]
    fn reads_lanelets_obstacles_and_planning_problems() {
        let File::Scenario(s) = parse(SCENARIO, "t.xml").unwrap() else {
            panic!("not a scenario")
        };
        assert_eq!(s.version, "2020a");
        assert_eq!(s.time_step, 0.1);
        assert_eq!(s.lanelets.len(), 2);
        assert_eq!(s.lanelets[0].adjacent_right, Some(2));
        assert_eq!(s.lanelets[1].adjacent_left, Some(1));
        assert_eq!(s.lanelets[1].successors, vec![3]);
        let o = &s.obstacles[0];
        assert_eq!(
            (o.id, o.kind.as_str(), o.length, o.width),
            (7, "truck", 12.0, 2.5)
        );
        assert_eq!(o.states.len(), 2);
        assert_eq!(o.states[1].step, 1);
        assert_eq!(o.states[1].orientation, Some(0.0));
        assert_eq!(
            s.planning_problems,
            vec![(
                100,
                State {
                    step: 0,
                    x: 5.0,
                    y: -5.0,
                    orientation: None,
                    velocity: None,
                    acceleration: None
                }
            )]
        );
    }

    #[test]
    fn reads_a_solution() {
        let text = r#"<CommonRoadSolution benchmark_id="KS1:TR2:DEU_Test-1_1_T-1:2020a">
  <ksTrajectory planningProblem="100">
    <ksState><x>5</x><y>-5</y><velocity>10</velocity><orientation>0</orientation><time>1</time></ksState>
    <ksState><x>4</x><y>-5</y><velocity>10</velocity><orientation>0</orientation><time>0</time></ksState>
  </ksTrajectory>
</CommonRoadSolution>"#;
        let File::Solution(s) = parse(text, "s.xml").unwrap() else {
            panic!("not a solution")
        };
        assert_eq!(s.scenario, "DEU_Test-1_1_T-1");
        assert_eq!((s.vehicle_type, s.planning_problem), (Some(1), 100));
        assert_eq!(
            s.states.iter().map(|s| s.step).collect::<Vec<_>>(),
            vec![0, 1]
        );
        assert_eq!(s.states[0].x, 4.0);
    }

    fn error_of(text: &str) -> String {
        parse(text, "bad.xml").unwrap_err().to_string()
    }

    #[test]
    fn bad_input_names_the_file_the_line_and_the_element() {
        let e = error_of("<commonRoad><lanelet id=\"1\">");
        assert!(
            e.starts_with("bad.xml:1:") && e.contains("malformed XML"),
            "{e}"
        );
        let e = error_of(&SCENARIO.replace("2020a", "2019z"));
        assert!(
            e.contains("bad.xml:2") && e.contains("unknown commonRoadVersion `2019z`"),
            "{e}"
        );
        let bad = SCENARIO.replace("<x>12</x>", "<x>twelve</x>");
        let line = bad.lines().position(|l| l.contains("<x>twelve")).unwrap() + 1;
        let e = error_of(&bad);
        assert!(
            e.starts_with(&format!("bad.xml:{line}:"))
                && e.contains("dynamicObstacle[id=7]/trajectory/state/position/point/x")
                && e.contains("`twelve`"),
            "{e}"
        );
        let no_motion = SCENARIO
            .replace(
                SCENARIO
                    .split("<initialState>")
                    .nth(1)
                    .unwrap()
                    .split("</initialState>")
                    .next()
                    .unwrap(),
                "",
            )
            .replace("<initialState></initialState>", "");
        let no_motion = no_motion.split("<trajectory>").next().unwrap().to_string()
            + "</dynamicObstacle></commonRoad>";
        let e = error_of(&no_motion);
        assert!(
            e.contains("dynamicObstacle[id=7]") && e.contains("without a `<trajectory>`"),
            "{e}"
        );
        // Its initial state alone is a vehicle seen once.
        let once = SCENARIO.split("<trajectory>").next().unwrap().to_string()
            + "</dynamicObstacle></commonRoad>";
        let File::Scenario(s) = parse(&once, "once.xml").unwrap() else {
            panic!("not a scenario")
        };
        assert_eq!(s.obstacles[0].states.len(), 1);
        let no_road = r#"<commonRoad commonRoadVersion="2018b" benchmarkID="X_Y-1_1_T-1" timeStepSize="0.1"></commonRoad>"#;
        assert!(error_of(no_road).contains("no `<lanelet>`"));
        let region = SCENARIO.replace(
            "<position><point><x>12</x><y>-1.7</y></point></position>",
            "<position><rectangle/></position>",
        );
        let e = error_of(&region);
        assert!(
            e.contains("state/position") && e.contains("`<point>`"),
            "{e}"
        );
        let e = error_of("<osm/>");
        assert!(e.contains("not a CommonRoad"), "{e}");
    }
}
