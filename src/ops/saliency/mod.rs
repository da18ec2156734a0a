//! What a network looks at: VisualBackProp's averaging, spreading and scaling of feature maps.

pub mod vbp;
