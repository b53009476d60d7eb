//! Live MAVLink shadow prediction beside a flying vehicle.
