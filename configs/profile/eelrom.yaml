# eelrom's defaults: nothing to change (docs/differences.md lists each choice and why).
{}
