//! A switch in the live shadow (`ustar shadow --model` of a switch folder): each history
//! segment (the rows between two breaks: a gap, a reboot) is a flight of its own, whose
//! first H rows are its warm start; the switch's rule picks the expert from them, as
//! `ustar replay` does for a recorded flight, and that expert predicts until the next break.

use std::sync::Mutex;

use super::score::{Prediction, Predictor, PredictorStream};
use crate::model::switch::{Switch, SwitchChoice};

/// A switch as the shadow's predictor, keeping each segment's choice for the summary.
#[derive(Debug)]
pub struct SwitchPredictor {
    switch: Switch,
    choices: Mutex<Vec<SwitchChoice>>,
}

impl SwitchPredictor {
    /// Wraps a loaded switch.
    pub fn new(switch: Switch) -> SwitchPredictor {
        SwitchPredictor {
            switch,
            choices: Mutex::new(Vec::new()),
        }
    }
    /// The switch.
    pub fn switch(&self) -> &Switch {
        &self.switch
    }
    /// Each segment's choice so far, in order.
    pub fn choices(&self) -> Vec<SwitchChoice> {
        self.choices.lock().expect("choices lock").clone()
    }
}

impl Predictor for SwitchPredictor {
    fn history(&self) -> usize {
        self.switch.nominal().history()
    }
    fn dt(&self) -> f64 {
        self.switch.nominal().dt()
    }
    /// Without the stream: the window is read as its own warm start.
    fn predict(&self, x: &[[f64; 12]], u: &[[f64; 4]], w: &[[f64; 3]]) -> Prediction {
        Predictor::predict(self.switch.choose(x, u, w).0, x, u, w)
    }
    fn stream(&self) -> Option<Box<dyn PredictorStream + '_>> {
        Some(Box::new(SwitchStream {
            owner: self,
            warm: (Vec::new(), Vec::new(), Vec::new()),
            expert: None,
        }))
    }
    fn switch_choices(&self) -> Option<Vec<SwitchChoice>> {
        Some(self.choices())
    }
}

type Rows = (Vec<[f64; 12]>, Vec<[f64; 4]>, Vec<[f64; 3]>);

struct SwitchStream<'a> {
    owner: &'a SwitchPredictor,
    /// The segment's rows until the warm start is complete.
    warm: Rows,
    /// The chosen expert's stream, once chosen.
    expert: Option<Box<dyn PredictorStream + 'a>>,
}

impl PredictorStream for SwitchStream<'_> {
    fn reset(&mut self) {
        self.warm = (Vec::new(), Vec::new(), Vec::new());
        self.expert = None;
    }
    fn push(&mut self, x: &[f64; 12], u: &[f64; 4], w: &[f64; 3]) {
        if let Some(e) = self.expert.as_mut() {
            e.push(x, u, w);
            return;
        }
        self.warm.0.push(*x);
        self.warm.1.push(*u);
        self.warm.2.push(*w);
        if self.warm.0.len() < self.owner.history() {
            return;
        }
        let (xs, us, ws) = std::mem::take(&mut self.warm);
        let (model, choice) = self.owner.switch.choose(&xs, &us, &ws);
        if let Some(c) = choice {
            self.owner.choices.lock().expect("choices lock").push(c);
        }
        let mut s = Predictor::stream(model).expect("a checkpoint streams");
        for k in 0..xs.len() {
            s.push(&xs[k], &us[k], &ws[k]);
        }
        self.expert = Some(s);
    }
    fn predict(&mut self) -> Option<Prediction> {
        self.expert.as_mut()?.predict()
    }
}
