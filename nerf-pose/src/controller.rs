//! The fly-through controller as pure functions on a [`CameraToWorld`] (OpenGL axes): move
//! along the camera's own axes, turn about them. A key handler maps keys to these.

use nalgebra::{UnitQuaternion, Vector3};

use crate::CameraToWorld;

/// A translation of the camera along its own axes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Move {
    /// Along the view direction (the camera's `-z`).
    Forward,
    /// Against the view direction.
    Backward,
    /// Along `-(view x up)`, the camera's `-x`.
    Left,
    /// Along `view x up`, the camera's `+x`.
    Right,
    /// Along the camera's up (`+y`).
    Up,
    /// Against the camera's up.
    Down,
}

/// A rotation of the camera about its own centre.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Turn {
    /// Yaw to the left, about the camera's up axis.
    Left,
    /// Yaw to the right.
    Right,
    /// Pitch up, about the camera's right axis.
    Up,
    /// Pitch down.
    Down,
}

/// The camera moved by `step` scene units in the direction `mv`; its orientation is kept.
///
/// ```
/// use approx::assert_relative_eq;
/// use nerf_pose::{Move, fly, pose_spherical};
/// let c2w = pose_spherical(0.0, -30.0, 4.0);
/// let closer = fly(&c2w, Move::Forward, 1.0);
/// assert_relative_eq!(closer.position().coords.norm(), 3.0, epsilon = 1e-12);
/// ```
pub fn fly(c2w: &CameraToWorld, mv: Move, step: f64) -> CameraToWorld {
    let local = match mv {
        Move::Forward => -Vector3::z(),
        Move::Backward => Vector3::z(),
        Move::Left => -Vector3::x(),
        Move::Right => Vector3::x(),
        Move::Up => Vector3::y(),
        Move::Down => -Vector3::y(),
    };
    let delta = c2w.direction_to_world(&local) * step;
    CameraToWorld::from_parts(c2w.rotation(), c2w.translation() + delta)
}

/// The camera turned by `angle_rad` radians in the direction `turn`; its position is kept.
pub fn turn(c2w: &CameraToWorld, turn: Turn, angle_rad: f64) -> CameraToWorld {
    // Right-handed: a positive turn about +y swings -z towards -x (left); about +x, -z towards +y (up).
    let (axis, sign) = match turn {
        Turn::Left => (Vector3::y_axis(), 1.0),
        Turn::Right => (Vector3::y_axis(), -1.0),
        Turn::Up => (Vector3::x_axis(), 1.0),
        Turn::Down => (Vector3::x_axis(), -1.0),
    };
    let local = UnitQuaternion::from_axis_angle(&axis, sign * angle_rad);
    CameraToWorld::from_parts(c2w.rotation() * local, c2w.translation())
}

/// What one key of the fly-through does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Action {
    /// Translate the camera.
    Move(Move),
    /// Rotate the camera.
    Turn(Turn),
    /// Multiply the move step by 1.5.
    Faster,
    /// Divide the move step by 1.5.
    Slower,
    /// Back to the starting pose.
    Reset,
    /// Save the current view (the pose does not change).
    Save,
}

impl Action {
    /// The action of a headless key letter: `w a s d` move, `q e` down and up, `j l` yaw,
    /// `i k` pitch, `+ -` step size, `r` reset, `p` save (case-insensitive).
    pub fn from_key(c: char) -> Option<Self> {
        Some(match c.to_ascii_lowercase() {
            'w' => Self::Move(Move::Forward),
            's' => Self::Move(Move::Backward),
            'a' => Self::Move(Move::Left),
            'd' => Self::Move(Move::Right),
            'q' => Self::Move(Move::Down),
            'e' => Self::Move(Move::Up),
            'j' => Self::Turn(Turn::Left),
            'l' => Self::Turn(Turn::Right),
            'i' => Self::Turn(Turn::Up),
            'k' => Self::Turn(Turn::Down),
            '+' | '=' => Self::Faster,
            '-' => Self::Slower,
            'r' => Self::Reset,
            'p' => Self::Save,
            _ => return None,
        })
    }

    /// Whether the action repeats while its key is held (moves and turns) rather than
    /// firing once per press.
    pub fn repeats(self) -> bool {
        matches!(self, Self::Move(_) | Self::Turn(_))
    }
}

/// A fly-through: the current pose, where it started, and the step sizes.
#[derive(Debug, Clone, PartialEq)]
pub struct Flight {
    /// The current pose.
    pub pose: CameraToWorld,
    /// The pose [`Action::Reset`] returns to.
    pub start: CameraToWorld,
    /// The move step in scene units.
    pub step: f64,
    /// The turn step in degrees.
    pub turn_deg: f64,
}

impl Flight {
    /// A flight from `start` moving 5% of its distance from the origin per step (at least
    /// 5e-5) unless `step` is given, turning `turn_deg` degrees per step.
    pub fn new(start: CameraToWorld, step: Option<f64>, turn_deg: f64) -> Self {
        let step = step.unwrap_or(0.05 * start.position().coords.norm().max(1e-3));
        Self {
            pose: start,
            start,
            step,
            turn_deg,
        }
    }

    /// Applies `action`; whether the pose changed.
    pub fn apply(&mut self, action: Action) -> bool {
        let before = self.pose;
        match action {
            Action::Move(m) => self.pose = fly(&self.pose, m, self.step),
            Action::Turn(t) => self.pose = turn(&self.pose, t, self.turn_deg.to_radians()),
            Action::Faster => self.step *= 1.5,
            Action::Slower => self.step /= 1.5,
            Action::Reset => self.pose = self.start,
            Action::Save => {}
        }
        self.pose != before
    }

    /// A mouse drag of `(dx, dy)` pixels at `deg_per_pixel`: yaw with x, pitch with y;
    /// whether the pose changed.
    pub fn drag(&mut self, dx: f64, dy: f64, deg_per_pixel: f64) -> bool {
        if dx.abs() + dy.abs() == 0.0 || !(dx.is_finite() && dy.is_finite()) {
            return false;
        }
        self.pose = turn(&self.pose, Turn::Right, (dx * deg_per_pixel).to_radians());
        self.pose = turn(&self.pose, Turn::Down, (dy * deg_per_pixel).to_radians());
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose_spherical;
    use approx::assert_relative_eq;

    #[test]
    fn every_key_letter_maps_and_others_do_not() {
        for c in "wasdqejlik+-=rp".chars() {
            assert!(Action::from_key(c).is_some(), "{c}");
            assert_eq!(
                Action::from_key(c),
                Action::from_key(c.to_ascii_uppercase())
            );
        }
        for c in "xyz0 !".chars() {
            assert_eq!(Action::from_key(c), None, "{c}");
        }
        assert!(Action::from_key('w').is_some_and(Action::repeats));
        assert!(!Action::from_key('r').is_some_and(Action::repeats));
    }

    #[test]
    fn flight_moves_resets_and_scales_its_step() {
        let start = pose_spherical(0.0, -30.0, 4.0);
        let mut f = Flight::new(start, None, 5.0);
        assert_relative_eq!(f.step, 0.2, epsilon = 1e-12);
        assert!(f.apply(Action::Move(Move::Forward)));
        assert_relative_eq!(f.pose.position().coords.norm(), 3.8, epsilon = 1e-12);
        assert!(!f.apply(Action::Faster));
        assert_relative_eq!(f.step, 0.3, epsilon = 1e-12);
        assert!(!f.apply(Action::Save));
        assert!(f.apply(Action::Turn(Turn::Left)));
        assert!(f.apply(Action::Reset));
        assert_eq!(f.pose, start);
        assert!(!f.apply(Action::Reset));
        // A drag of nothing, or of NaN, leaves the pose alone.
        assert!(!f.drag(0.0, 0.0, 0.3));
        assert!(!f.drag(f64::NAN, 1.0, 0.3));
        assert_eq!(f.pose, start);
        assert!(f.drag(10.0, 0.0, 0.3));
        assert_relative_eq!(f.pose.position(), start.position(), epsilon = 1e-12);
    }
}
