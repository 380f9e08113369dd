"""GigE Vision cameras in pure Python (docs/protocols/gige-vision.md): GVCP control,
GenICam XML features, GVSP streaming."""
