//! Control-surface roles, numbered as PX4 v1.16's `CA_SV_CS{n}_TYPE`, and PX4's default
//! torque shares for each.

/// Role of a control surface, numbered as PX4 v1.16's `CA_SV_CS{n}_TYPE`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SurfaceRole {
    /// 0: not set.
    None,
    /// 1.
    LeftAileron,
    /// 2.
    RightAileron,
    /// 3.
    Elevator,
    /// 4.
    Rudder,
    /// 5.
    LeftElevon,
    /// 6.
    RightElevon,
    /// 7.
    LeftVTail,
    /// 8.
    RightVTail,
    /// 9.
    LeftFlap,
    /// 10.
    RightFlap,
    /// 11.
    Airbrake,
    /// 12.
    Custom,
    /// 13.
    LeftATail,
    /// 14.
    RightATail,
    /// 15.
    SingleChannelAileron,
    /// 16.
    SteeringWheel,
    /// 17.
    LeftSpoiler,
    /// 18.
    RightSpoiler,
}

const ROLES: [(SurfaceRole, &str); 19] = [
    (SurfaceRole::None, "none"),
    (SurfaceRole::LeftAileron, "left_aileron"),
    (SurfaceRole::RightAileron, "right_aileron"),
    (SurfaceRole::Elevator, "elevator"),
    (SurfaceRole::Rudder, "rudder"),
    (SurfaceRole::LeftElevon, "left_elevon"),
    (SurfaceRole::RightElevon, "right_elevon"),
    (SurfaceRole::LeftVTail, "left_v_tail"),
    (SurfaceRole::RightVTail, "right_v_tail"),
    (SurfaceRole::LeftFlap, "left_flap"),
    (SurfaceRole::RightFlap, "right_flap"),
    (SurfaceRole::Airbrake, "airbrake"),
    (SurfaceRole::Custom, "custom"),
    (SurfaceRole::LeftATail, "left_a_tail"),
    (SurfaceRole::RightATail, "right_a_tail"),
    (SurfaceRole::SingleChannelAileron, "single_channel_aileron"),
    (SurfaceRole::SteeringWheel, "steering_wheel"),
    (SurfaceRole::LeftSpoiler, "left_spoiler"),
    (SurfaceRole::RightSpoiler, "right_spoiler"),
];

impl SurfaceRole {
    /// From PX4's type number.
    pub fn from_px4(n: i64) -> Option<SurfaceRole> {
        usize::try_from(n)
            .ok()
            .and_then(|i| ROLES.get(i))
            .map(|r| r.0)
    }
    /// From a role name (`left_aileron`) or a type number as text.
    pub fn from_name(s: &str) -> Option<SurfaceRole> {
        if let Ok(n) = s.parse::<i64>() {
            return Self::from_px4(n);
        }
        let s = s.to_ascii_lowercase().replace(['-', ' '], "_");
        ROLES.iter().find(|r| r.1 == s).map(|r| r.0)
    }
    /// The role's name.
    pub fn name(self) -> &'static str {
        ROLES
            .iter()
            .find(|r| r.0 == self)
            .map(|r| r.1)
            .unwrap_or("none")
    }
    /// PX4's default torque shares (roll, pitch, yaw) for the role, used only when the
    /// log or airframe file gives none. Flaps, spoilers, airbrakes and wheels make no
    /// torque.
    pub fn default_torque(self) -> [f64; 3] {
        match self {
            SurfaceRole::LeftAileron => [-0.5, 0.0, 0.0],
            SurfaceRole::RightAileron => [0.5, 0.0, 0.0],
            SurfaceRole::SingleChannelAileron => [1.0, 0.0, 0.0],
            SurfaceRole::Elevator => [0.0, 1.0, 0.0],
            SurfaceRole::Rudder => [0.0, 0.0, 1.0],
            SurfaceRole::LeftElevon => [-0.5, 0.5, 0.0],
            SurfaceRole::RightElevon => [0.5, 0.5, 0.0],
            SurfaceRole::LeftVTail => [0.0, 0.5, 0.5],
            SurfaceRole::RightVTail => [0.0, 0.5, -0.5],
            SurfaceRole::LeftATail => [0.0, 0.5, -0.5],
            SurfaceRole::RightATail => [0.0, 0.5, 0.5],
            _ => [0.0, 0.0, 0.0],
        }
    }
}
